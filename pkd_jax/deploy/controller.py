"""Feed-forward gravity compensation with friction compensation (paper eq. 21-23).

For a configuration q, a dual model gives the holding torques after positive and after
negative motion, tau+ and tau- (the two nets of eq. 19, or the PTM's two polynomials). The
controller splits them into a configuration part and a direction part (eq. 21),

    tau_c = (tau+ + tau-) / 2,        tau_d = (tau+ - tau-) / 2,

weights the direction part by the motion of each joint since the last control tick (eq. 22),

    xi_i(dq_i) = 0                                            |dq_i| <= dq_db_i
               = sgn(dq_i) alpha_i (|dq_i| - dq_db_i) / (dq_s_i - dq_db_i)   dq_db_i < |dq_i| < dq_s_i
               = sgn(dq_i) alpha_i                            |dq_i| >= dq_s_i

and commands (eq. 23) u = f_n^-1(tau_c + xi * tau_d), clamped to the safe torque limits.

Units. ``dq`` is the change of joint position since the last control tick (rad per tick), not
a velocity; the settings and their conversion from the dVRK json's velocities live in
:mod:`pkd_jax.deploy.settings`.

Normalised vs N*m form. f_n^-1(a) = a * sigma_out + mu_out is affine with the same map for
both nets, so f_n^-1((a+ + a-)/2 + xi (a+ - a-)/2) = (tau+ + tau-)/2 + xi (tau+ - tau-)/2:
the mean mu_out cancels in the difference. Working on the N*m outputs of
:func:`pkd_jax.core.model.predict_both` or :func:`pkd_jax.teacher.mlse4pol.ptm_both` is therefore the same
as the paper's normalised form (:func:`command_normalised`; tested). The same policy serves
the PTM and any learner.

Bad input. Called with concrete arrays, :func:`command` raises ValueError for NaN / inf in
tau+, tau- or dq. Under ``jit`` / ``vmap`` (tracers, no raising possible) a non-finite dq
counts as "no motion" (xi = 0) and a non-finite torque is replaced by the clamp of 0 to the
safe limits, so the output is never NaN.
"""
from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from pkd_jax.core.jaxutil import is_tracer
from pkd_jax.core.model import predict_both
from pkd_jax.core.nets import DualNet
from pkd_jax.core.normalisation import Stats, denormalise_out
from pkd_jax.deploy.settings import (
    CONTROL_PERIOD,
    DVRK_DEFAULTS,
    FIELDS,
    GCSettings,
    check_settings,
    default_settings,
    make_settings,
    settings_from_dvrk,
    with_limits,
)
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_both


# ----------------------------------------------------------------------------- eq. 21 - 23
def _check_finite(name: str, x) -> None:
    if is_tracer(x):
        return
    a = np.asarray(x)
    if not np.all(np.isfinite(a)):
        idx = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"controller: {name} contains NaN or inf (first at index {tuple(int(i) for i in idx)})")


def split(tau_pos: jnp.ndarray, tau_neg: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Eq. 21: (tau_c, tau_d) = ((tau+ + tau-) / 2, (tau+ - tau-) / 2)."""
    return 0.5 * (tau_pos + tau_neg), 0.5 * (tau_pos - tau_neg)


def xi(dq: jnp.ndarray, s: GCSettings) -> jnp.ndarray:
    """Eq. 22: friction-compensation weight per joint, in [-alpha, alpha].

    ``dq`` (..., n) is the change of joint position since the last control tick (rad per tick);
    0 inside the dead band |dq| <= dq_db, a linear ramp to sgn(dq) alpha at |dq| = dq_sat,
    continuous at both ends. A non-finite dq gives 0 (only reachable under jit; see the module
    docstring).
    """
    dq = jnp.asarray(dq)
    db = jnp.asarray(s.dq_db, dq.dtype)
    sat = jnp.asarray(s.dq_sat, dq.dtype)
    alpha = jnp.asarray(s.alpha, dq.dtype)
    ramp = jnp.clip((jnp.abs(dq) - db) / (sat - db), 0.0, 1.0)
    out = jnp.sign(dq) * alpha * ramp
    return jnp.where(jnp.isfinite(dq), out, 0.0)


def clamp(tau: jnp.ndarray, s: GCSettings) -> jnp.ndarray:
    """Clamp torques to [tau_lower, tau_upper]; a non-finite entry becomes clip(0)."""
    tau = jnp.asarray(tau)
    lo = jnp.asarray(s.tau_lower, tau.dtype)
    hi = jnp.asarray(s.tau_upper, tau.dtype)
    safe = jnp.where(jnp.isfinite(tau), tau, 0.0)
    return jnp.clip(safe, lo, hi)


def command(tau_pos: jnp.ndarray, tau_neg: jnp.ndarray, dq: jnp.ndarray, s: GCSettings) -> jnp.ndarray:
    """Eq. 23 on N*m outputs: u = clamp(tau_c + xi(dq) * tau_d), batched over leading axes.

    Equal to the paper's normalised form f_n^-1(tau_c,n + xi tau_d,n) (see the module
    docstring and :func:`command_normalised`). Raises ValueError for NaN / inf inputs when
    called with concrete arrays.
    """
    for name, x in (("tau_pos", tau_pos), ("tau_neg", tau_neg), ("dq", dq)):
        _check_finite(name, x)
    tau_pos, tau_neg, dq = jnp.asarray(tau_pos), jnp.asarray(tau_neg), jnp.asarray(dq)
    if tau_pos.shape != tau_neg.shape:
        raise ValueError(f"command: tau_pos {tau_pos.shape} and tau_neg {tau_neg.shape} differ")
    if tau_pos.shape[-1] != s.n or dq.shape[-1] != s.n:
        raise ValueError(f"command: torques have {tau_pos.shape[-1]} joints, dq {dq.shape[-1]}, "
                         f"the settings {s.n}")
    tc, td = split(tau_pos, tau_neg)
    return clamp(tc + xi(dq, s).astype(tc.dtype) * td, s)


def command_normalised(na_pos: jnp.ndarray, na_neg: jnp.ndarray, dq: jnp.ndarray, s: GCSettings,
                       stats: Stats) -> jnp.ndarray:
    """Eq. 21-23 literally: split and weight the normalised net outputs, then f_n^-1, clamp."""
    for name, x in (("na_pos", na_pos), ("na_neg", na_neg), ("dq", dq)):
        _check_finite(name, x)
    tc, td = split(jnp.asarray(na_pos), jnp.asarray(na_neg))
    return clamp(denormalise_out(stats, tc + xi(dq, s).astype(tc.dtype) * td), s)


def model_command(params: DualNet, stats: Stats, q: jnp.ndarray, dq: jnp.ndarray,
                  revolute: Sequence[bool], s: GCSettings) -> jnp.ndarray:
    """Gravity-compensation command of a trained dual net at q with last motion dq."""
    _check_finite("q", q)
    return command(*predict_both(params, stats, jnp.asarray(q), revolute), dq, s)


def ptm_command(theta: PTMParams, q: jnp.ndarray, dq: jnp.ndarray, s: GCSettings) -> jnp.ndarray:
    """Gravity-compensation command of the physical teacher model at q with last motion dq."""
    _check_finite("q", q)
    return command(*ptm_both(theta, jnp.asarray(q)), dq, s)


__all__ = [
    "CONTROL_PERIOD", "DVRK_DEFAULTS", "FIELDS", "GCSettings", "check_settings", "clamp", "command", "default_settings",
    "command_normalised", "make_settings", "model_command", "ptm_command", "settings_from_dvrk",
    "split", "with_limits", "xi",
]
