"""Losses of LfS (eq. 17) and PKD (eq. 18, 24), and the lambda schedule."""
from __future__ import annotations

import jax.numpy as jnp

LOSSES = ("smooth_l1", "mse", "huber", "cauchy")
MIXES = ("convex", "additive")

# Scales of the robust losses, in normalised output units (eq. 13: 1 = one standard deviation
# of the training torques). 1.345 and 2.385 are the classic 95 %-efficiency tuning constants of
# the Huber and Cauchy M-estimators for unit noise scale (Holland & Welsch 1977).
HUBER_DELTA = 1.345
CAUCHY_SCALE = 2.385


def huber(d: jnp.ndarray, delta: float = HUBER_DELTA) -> jnp.ndarray:
    """rho(d) = d^2 / 2 for |d| <= delta, delta (|d| - delta / 2) beyond (Huber 1964)."""
    a = jnp.abs(d)
    return jnp.where(a <= delta, 0.5 * d * d, delta * (a - 0.5 * delta))


def cauchy(d: jnp.ndarray, c: float = CAUCHY_SCALE) -> jnp.ndarray:
    """rho(d) = c^2 / 2 log(1 + (d / c)^2) (Cauchy / Lorentzian); rho'(d) = d / (1 + (d / c)^2)."""
    return 0.5 * c * c * jnp.log1p((d / c) ** 2)


def elementwise(kind: str, pred: jnp.ndarray, target: jnp.ndarray, beta: float = 1.0) -> jnp.ndarray:
    """Per-element loss: SmoothL1 (Huber with ``beta``, as torch.nn.SmoothL1Loss), squared
    error, :func:`huber` (scale HUBER_DELTA) or :func:`cauchy` (scale CAUCHY_SCALE)."""
    d = pred - target
    if kind == "smooth_l1":
        a = jnp.abs(d)
        return jnp.where(a < beta, 0.5 * d * d / beta, a - 0.5 * beta)
    if kind == "mse":
        return d * d
    if kind == "huber":
        return huber(d)
    if kind == "cauchy":
        return cauchy(d)
    raise ValueError(f"unknown loss {kind!r}; choose one of {LOSSES}")


def masked_loss(kind: str, pred: jnp.ndarray, target: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
    """Mean of the per-element loss over the real rows (mask 1) and all joints.

    Padding rows (mask 0) contribute nothing, so a padded set gives exactly the loss of the
    unpadded one. An all-zero mask gives 0. A per-joint mask (the shape of ``pred``) averages
    over the entries with mask 1: a joint whose direction is unknown in a row does not move
    the loss; an all-ones per-joint mask gives the row mask's value.
    """
    e = elementwise(kind, pred, target)
    if mask.ndim == e.ndim:
        w = mask.astype(e.dtype)
        return (w * e).sum() / jnp.maximum(w.sum(), 1.0)
    e = e.mean(-1)
    w = mask.astype(e.dtype)
    return (w * e).sum() / jnp.maximum(w.sum(), 1.0)


def lam_schedule(epoch, lam0, lam1, steps) -> jnp.ndarray:
    """lambda(t): linear from lam0 at t = 0 to lam1 at t = steps, constant after (paper Sec. III-C).

    ``steps`` <= 0 means lambda = lam1 from the start.
    """
    steps = jnp.asarray(steps, jnp.float32)
    frac = jnp.where(steps > 0, jnp.clip(jnp.asarray(epoch, jnp.float32) / jnp.maximum(steps, 1.0), 0.0, 1.0), 1.0)
    return lam0 + (lam1 - lam0) * frac


def pkd_mix(l_sys, l_ptm, lam, mix: str = "convex") -> jnp.ndarray:
    """Eq. 24 without the L2 term: (1 - lam) L_sys + lam L_ptm ("convex", the paper) or
    L_sys + lam L_ptm ("additive", the reference code on real arms)."""
    if mix == "convex":
        return (1.0 - lam) * l_sys + lam * l_ptm
    if mix == "additive":
        return l_sys + lam * l_ptm
    raise ValueError(f"unknown PKD mix {mix!r}; choose one of {MIXES}")
