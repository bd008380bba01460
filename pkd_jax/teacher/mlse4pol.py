"""The physical teacher model (PTM): the dVRK MLSE4POL gravity + disturbance model.

    tau(q, u) = g dpsi/dq(q) theta_g + u P(q; theta_pos) + (1 - u) P(q; theta_neg)

(the analytical model of the paper's Sec. III-B / eq. 20; the mathematics is in
``docs/method.md``). Linear in its parameters, so it is identified by least squares.
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.constants import GRAVITY
from pkd_jax.core.files import read_json
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.nets import select
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.teacher import mtm_basis
from pkd_jax.teacher.mtm_basis import N_GRAVITY

DEGREE = 4


class PTMParams(NamedTuple):
    theta_g: jnp.ndarray    # (10,) lumped gravity parameters
    theta_pos: jnp.ndarray  # (n, 5) per-joint polynomial after positive motion, constant term first
    theta_neg: jnp.ndarray  # (n, 5) the same after negative motion


def psi_mtm(q: jnp.ndarray, xp=jnp) -> jnp.ndarray:
    """The MTM's 10 potential basis functions (:func:`pkd_jax.teacher.mtm_basis.psi_mtm`), by
    default in ``jax.numpy``."""
    return mtm_basis.psi_mtm(q, xp)


@functools.partial(jax.jit, static_argnames="psi")
def gravity_regressor(q: jnp.ndarray, psi=psi_mtm) -> jnp.ndarray:
    """(..., n, 10): g * dpsi/dq, transposed so that tau_g = regressor @ theta_g. One compiled
    program per shape and basis ``psi`` (a hashable callable), not one per primitive."""
    jac = jax.jacfwd(psi)
    f = lambda x: GRAVITY * jac(x).T  # K, n) -> (n, K
    flat = q.reshape(-1, q.shape[-1])
    return jax.vmap(f)(flat).reshape(q.shape + (-1,))


def vandermonde(q: jnp.ndarray, degree: int = DEGREE) -> jnp.ndarray:
    """(..., n, degree + 1): q_j^k, k = 0..degree, per joint."""
    return q[..., None] ** jnp.arange(degree + 1, dtype=q.dtype)


def ptm_both(theta: PTMParams, q: jnp.ndarray, psi=psi_mtm) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(tau+, tau-) of the teacher for configurations q (..., n)."""
    tg = jnp.einsum("...jk,k->...j", gravity_regressor(q, psi), theta.theta_g)
    v = vandermonde(q, theta.theta_pos.shape[-1] - 1)
    return (tg + jnp.einsum("...jk,jk->...j", v, theta.theta_pos),
            tg + jnp.einsum("...jk,jk->...j", v, theta.theta_neg))


@functools.partial(jax.jit, static_argnames="psi")
def ptm_predict(theta: PTMParams, q: jnp.ndarray, u: jnp.ndarray, psi=psi_mtm) -> jnp.ndarray:
    """tau(q, u) of the teacher (eq. 20 with the direction select of eq. 19), batched over
    leading axes of q and u; one compiled program per shape and basis."""
    return select(u, *ptm_both(theta, q, psi))


def design_matrix(q, u, degrees=None, psi=psi_mtm) -> np.ndarray:
    """(N * n, K + 2 n (DEGREE + 1)) float64 regressor rows of eq. 20 for samples (q, u) (N, n):
    per joint the row [g dpsi/dq, u V(q), (1 - u) V(q)] (V the per-joint Vandermonde block),
    joint j's polynomial columns above ``degrees[j]`` (default DEGREE) zero; A x = tau.reshape(-1)
    with x = (theta_g, theta_pos.ravel(), theta_neg.ravel())."""
    q = np.asarray(q, np.float64)
    u = np.asarray(u, np.float64)
    n_s, n = q.shape
    deg = np.full(n, DEGREE) if degrees is None else np.asarray(degrees, int)
    with jax.enable_x64(True):
        yg = np.asarray(gravity_regressor(jnp.asarray(q), psi))             # (N, n, K)
    k, p1 = yg.shape[-1], DEGREE + 1
    v = q[..., None] ** np.arange(p1)                                       # (N, n, 5)
    cols = np.arange(p1)[None, :] <= deg[:, None]                           # (n, 5)
    a = np.zeros((n_s, n, k + 2 * n * p1))
    a[..., :k] = yg
    for j in range(n):
        a[:, j, k + j * p1:k + (j + 1) * p1] = u[:, j:j + 1] * v[:, j] * cols[j]
        a[:, j, k + (n + j) * p1:k + (n + j + 1) * p1] = (1 - u[:, j:j + 1]) * v[:, j] * cols[j]
    return a.reshape(n_s * n, -1)


def identify(q, u, tau, mask=None, degrees=None, ridge: float = 1e-9, psi=psi_mtm) -> PTMParams:
    """Least-squares fit of (theta_g, theta_pos, theta_neg) from measured (q, u, tau).

    One regularised linear least-squares problem over the stacked regressor rows
    [g dpsi/dq, u V(q), (1 - u) V(q)] (float64 on the host). ``degrees`` (per joint, <= 4)
    limits a joint's polynomial order (the dVRK "1POL" joints); unused coefficients are 0.
    ``mask``: a row mask (N,) or a per-joint mask (N, n), whose zero entries drop that joint's
    regressor row of that sample (its torque is not fitted where its direction is unknown).
    """
    q = np.asarray(q, np.float64)
    u = np.asarray(u, np.float64)
    tau = np.asarray(tau, np.float64)
    if q.ndim != 2 or u.shape != q.shape or tau.shape != q.shape:
        raise ValueError(f"identify: q, u, tau must share a shape (N, n); got {q.shape}, {u.shape}, {tau.shape}")
    w = np.ones(q.shape) if mask is None else np.asarray(mask, np.float64)
    w = np.broadcast_to(w if w.ndim == 2 else w[:, None], q.shape)
    keep = w.max(-1) > 0
    q, u, tau, w = q[keep], u[keep], tau[keep], w[keep]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau))):
        raise ValueError("identify: q or tau contains NaN or inf")
    n = q.shape[1]
    deg = np.full(n, DEGREE) if degrees is None else np.asarray(degrees, int)
    entries = w.reshape(-1) > 0                                            # regressor rows kept
    a = design_matrix(q, u, deg, psi)[entries]
    k = a.shape[1] - 2 * n * (DEGREE + 1)
    cols = (np.arange(DEGREE + 1)[None, :] <= deg[:, None])                # (n, 5)
    b = tau.reshape(-1)[entries]
    scale = np.maximum(np.linalg.norm(a, axis=0), 1e-12)
    an = a / scale
    lhs = an.T @ an + ridge * np.eye(an.shape[1])
    x = np.linalg.solve(lhs, an.T @ b) / scale
    tp = x[k:k + n * (DEGREE + 1)].reshape(n, DEGREE + 1)
    tn = x[k + n * (DEGREE + 1):].reshape(n, DEGREE + 1)
    f32 = lambda z: jnp.asarray(z, jnp.float32)
    return PTMParams(f32(x[:k]), f32(tp * cols), f32(tn * cols))


ORDERS = (1, 2, 3, 4)
"""Polynomial orders of the direction terms tried by :func:`identify_on_valid`."""
RIDGES = (1e-6, 1e-4, 1e-2, 1e-1)
"""Ridge weights tried by :func:`identify_on_valid`."""


def identify_on_valid(train, valid, psi=psi_mtm):
    """Least-squares PTM (potential basis ``psi``) with polynomial order and ridge chosen on the
    validation set.

    (A 4-point-per-joint grid cannot determine 4th-order polynomials; an unregularised fit
    extrapolates wildly between the grid points.)
    """
    best = None
    for deg in ORDERS:
        for ridge in RIDGES:
            th = identify(train.q, train.u, train.tau, train.mask, degrees=[deg] * train.q.shape[-1], ridge=ridge,
                          psi=psi)
            err = float(np.mean(rrmse(ptm_predict(th, valid.q, valid.u, psi), valid.tau, valid.mask)))
            if best is None or err < best[0]:
                best = (err, th, {"degree": deg, "ridge": ridge, "valid_avg_rrmse": 100 * err})
    return best[1], best[2]


def from_dvrk_json(path: str | Path) -> PTMParams:
    """Read the MLSE4POL parameters from a dVRK ``gc-<ARM>-<SN>.json``.

    ``GC_controller.gc_dynamic_params_pos`` / ``_neg``: 40 numbers each, theta_g (10) then
    6 joints x 5 coefficients (joint-major, constant first); theta_g is shared.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"PTM json not found: {path}")
    d = read_json(path)
    if not isinstance(d, dict):
        raise ValueError(f"{path}: expected a JSON object")
    gc = d.get("GC_controller")
    if not isinstance(gc, dict):
        raise ValueError(f"{path}: missing field 'GC_controller'")
    vec = {}
    for f in ("gc_dynamic_params_pos", "gc_dynamic_params_neg"):
        if f not in gc:
            raise ValueError(f"{path}: missing field 'GC_controller.{f}'")
        a = np.asarray(gc[f], np.float64)
        if a.shape != (N_GRAVITY + 6 * (DEGREE + 1),):
            raise ValueError(f"{path}: 'GC_controller.{f}' must hold 40 numbers, has {a.size}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: 'GC_controller.{f}' contains NaN or inf")
        vec[f] = a
    pos, neg = vec["gc_dynamic_params_pos"], vec["gc_dynamic_params_neg"]
    if not np.allclose(pos[:N_GRAVITY], neg[:N_GRAVITY], rtol=1e-9, atol=1e-12):
        raise ValueError(f"{path}: the gravity parameters (first 10) of gc_dynamic_params_pos and _neg differ")
    f32 = lambda z: jnp.asarray(z, jnp.float32)
    return PTMParams(f32(pos[:N_GRAVITY]), f32(pos[N_GRAVITY:].reshape(6, DEGREE + 1)),
                     f32(neg[N_GRAVITY:].reshape(6, DEGREE + 1)))


def sample_ptm(key: jax.Array, theta: PTMParams, n: int, limits: JointLimits,
               psi=psi_mtm) -> Samples:
    """D_PTM: ``n`` (paper: T^p = 30000) teacher samples, q uniform inside the arm's own joint
    limits (and coupling limit), u random per joint, tau from the teacher."""
    kq, ku = jax.random.split(key)
    q = sample_q(kq, n, limits)
    u = sample_u(ku, n, q.shape[-1])
    tau = ptm_predict(theta, q, u, psi)
    return Samples(q, u, tau.astype(jnp.float32), jnp.ones((n,), jnp.float32))


def residual_samples(theta: PTMParams, s: Samples, psi=psi_mtm) -> Samples:
    """The same samples with the teacher's prediction subtracted: targets of a residual
    learner tau_hat = PTM(q, u) + net(q, u). Teacher samples become zero targets, so PKD on
    the residual pulls the correction towards 0 where there are no data."""
    return s._replace(tau=(s.tau - ptm_predict(theta, s.q, s.u, psi)).astype(s.tau.dtype))
