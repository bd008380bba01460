"""Potential basis functions psi(q) for the teacher's gravity model of any standard-DH revolute arm.

The teacher (:mod:`pkd_jax.teacher.mlse4pol`) models the gravity torque as ``g * dpsi/dq(q) @ theta_g``
with a potential basis ``psi: (n,) -> (K,)``, so that U(q) = g * psi(q) . theta_g. For a serial
arm this holds exactly with the *barycentric* (lumped) parameters: the gravitational potential,
like the whole rigid-body dynamics, is linear in the inertial parameters of the links
(Atkeson, An and Hollerbach 1986; Khalil and Dombre, *Modeling, Identification and Control of
Robots*, ch. 12). With link i's centre of mass c_i in its DH frame i and T_i(q) the pose of that
frame in the world (z up, gravity -g z),

    U(q) = sum_i m_i g z_com,i(q) = g sum_i ( m_i T_i[2, 3](q) + (m_i c_i) . T_i[2, :3](q) ),

linear in the 4 parameters (m_i, m_i c_i,x, m_i c_i,y, m_i c_i,z) of each link. So

    psi(q) = concat_i [ T_i[2, 3], T_i[2, 0], T_i[2, 1], T_i[2, 2] ]     (the potential over g),

theta_g = concat_i [ m_i, m_i c_i ] (kg, kg m), and ``teacher.gravity_regressor`` (which
multiplies dpsi/dq by ``pkd_jax.core.constants.GRAVITY`` = 9.81) turns it into torques. The hand-derived
``teacher.psi_mtm`` (10 functions) is the same idea with the MTM's identifiable combinations
worked out by hand; :func:`dh_potential_basis` gets there automatically for any DH table.

Identifiability. Columns whose gradient vanishes everywhere (a link whose frame moves only about
the vertical joint 1, e.g. link 1 of an arm whose first axis is vertical) are dropped by default
(``drop_constant``). Other columns stay linearly dependent (frames that share an origin, links
whose centre of mass is only seen in combination with the next link's): the least squares of
``teacher.identify`` is then rank deficient, and its small ridge (1e-9 on column-normalised
regressors) picks one of the equivalent solutions: predictions are unaffected
(``tests/arms/test_arm7.py`` checks that pure gravity is reproduced to < 1e-3 RRMSE). Pass
``independent=True`` to keep only a maximal independent subset of the columns (pivoted QR of
the regressor at random configurations), i.e. a set of base parameters.
"""
from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from pkd_jax.arms.kinematics import dh_frames

PER_LINK = ("m", "mcx", "mcy", "mcz")
"""Names of the 4 lumped parameters of a link, in the order of its 4 psi columns."""


def _check_dh(dh) -> np.ndarray:
    dh = np.asarray(dh, dtype=np.float64)
    if dh.ndim != 2 or dh.shape[1] != 4 or dh.shape[0] < 1:
        raise ValueError(f"dh_potential_basis: dh must be (n, 4) rows [alpha, a, d, theta_offset], "
                         f"got shape {dh.shape}")
    if not np.all(np.isfinite(dh)):
        raise ValueError("dh_potential_basis: dh contains NaN or inf")
    return dh


def full_basis(dh) -> Callable[[jnp.ndarray], jnp.ndarray]:
    """psi(q) (n,) -> (4n,): for every link i, [T_i[2,3], T_i[2,0], T_i[2,1], T_i[2,2]]
    of standard DH frame i (world z up), all columns kept. Computes in q's dtype."""
    dh = _check_dh(dh)
    n = dh.shape[0]

    def psi(q):
        q = jnp.asarray(q)
        if q.shape != (n,):
            raise ValueError(f"psi: q must have shape ({n},), got {tuple(q.shape)}")
        return jnp.concatenate([jnp.stack([T[2, 3], T[2, 0], T[2, 1], T[2, 2]]) for T in dh_frames(q, dh)])

    return psi


@functools.lru_cache(maxsize=32)
def _probe_jacobians(dh_bytes: bytes, n: int, n_probe: int, seed: int) -> np.ndarray:
    """(n_probe n, 4n) float64 dpsi/dq^T of :func:`full_basis` at random configurations in
    [-pi, pi]^n, stacked (cached per DH table)."""
    dh = np.frombuffer(dh_bytes, np.float64).reshape(n, 4)
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, (n_probe, n))
    psi = full_basis(dh)
    with jax.enable_x64(True):
        jac = jax.jit(jax.vmap(lambda x: jax.jacfwd(psi)(x).T))(jnp.asarray(q, jnp.float64))
        jac = np.asarray(jac).reshape(-1, 4 * n)
    jac.setflags(write=False)
    return jac


def basis_columns(dh, drop_constant: bool = True, independent: bool = False,
                  n_probe: int = 64, seed: int = 0, tol: float = 1e-9) -> np.ndarray:
    """Indices (into :func:`full_basis`'s 4n columns) of the columns kept by
    :func:`dh_potential_basis`.

    Decided numerically on ``n_probe`` random configurations in [-pi, pi]^n (the structure of
    the kinematics, not the joint limits): a column is constant if its gradient is below ``tol``
    everywhere; ``independent`` keeps the pivot columns of a rank-revealing (pivoted) QR of the
    stacked, column-normalised regressor.
    """
    dh = _check_dh(dh)
    n = dh.shape[0]
    jac = _probe_jacobians(np.ascontiguousarray(dh).tobytes(), n, int(n_probe), int(seed))  # (m n, 4n)
    return select_columns(jac, drop_constant, independent, tol)


def select_columns(jac: np.ndarray, drop_constant: bool = True, independent: bool = False,
                   tol: float = 1e-9) -> np.ndarray:
    """Kept column indices of a stacked basis jacobian (rows: probe configurations x joints):
    a column is constant if its gradient norm is below ``tol`` (relative); ``independent``
    keeps the pivot columns of a rank-revealing (pivoted) QR of the column-normalised matrix.
    The one rule of both the DH and the MJCF bases."""
    norms = np.linalg.norm(jac, axis=0)
    keep = np.arange(jac.shape[1])
    if drop_constant or independent:
        keep = keep[norms > tol * max(1.0, float(norms.max()))]
    if independent and keep.size:
        a = jac[:, keep] / norms[keep]
        _, r, piv = scipy.linalg.qr(a, mode="economic", pivoting=True)
        diag = np.abs(np.diag(r))
        rank = int(np.sum(diag > 1e-8 * diag[0]))
        keep = np.sort(keep[piv[:rank]])
    return keep


class PotentialBasis:
    """A jitted potential basis psi(q): (n,) -> (K,), callable like any function (so it goes
    wherever ``teacher`` takes ``psi``), with its metadata.

    columns: (K,) indices into :func:`full_basis`'s 4n columns; names: e.g. "mcx3" (m_3 c_3,x);
    n_joints: n. Jitted because ``teacher.gravity_regressor`` applies ``vmap(jacfwd(psi))``
    eagerly: one compiled call instead of hundreds of small dispatched operations.
    """

    def __init__(self, dh, columns):
        full = full_basis(dh)
        cols = tuple(int(c) for c in columns)
        self.columns = np.asarray(cols, np.int64)
        self.names = tuple(f"{PER_LINK[c % 4]}{c // 4 + 1}" for c in cols)
        self.n_joints = int(np.asarray(dh).shape[0])

        def psi(q):
            v = full(q)
            return jnp.stack([v[c] for c in cols])  # static indices

        self._fn = jax.jit(psi)

    def __call__(self, q):
        return self._fn(q)

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return f"PotentialBasis({self.n_joints} joints, {len(self)} columns: {', '.join(self.names)})"


def dh_potential_basis(dh, drop_constant: bool = True, independent: bool = False,
                       n_probe: int = 64, seed: int = 0) -> PotentialBasis:
    """The teacher's potential basis psi (pass it as ``psi=`` to ``teacher.identify``,
    ``ptm_predict``, ``sample_ptm``, ...) for a standard-DH arm of revolute joints.

    psi(q): (n,) -> (K,), U(q) = GRAVITY * psi(q) . theta_g exactly for the true lumped link
    parameters theta_g = [m_i, m_i c_i] (module docstring), so the teacher's gravity part can
    represent the arm's gravity exactly. ``drop_constant`` / ``independent``: see
    :func:`basis_columns`; the kept column indices are in ``psi.columns`` and their names
    in ``psi.names`` (:class:`PotentialBasis`). Equal arguments return the same object.
    """
    dh = _check_dh(dh)
    cols = tuple(int(c) for c in basis_columns(dh, drop_constant, independent, n_probe, seed))
    return _cached_basis(np.ascontiguousarray(dh).tobytes(), dh.shape[0], cols)


@functools.lru_cache(maxsize=32)
def _cached_basis(dh_bytes: bytes, n: int, cols: tuple) -> PotentialBasis:
    """One :class:`PotentialBasis` per (DH table, columns): the same jitted function, so its
    compilations are reused by every caller."""
    return PotentialBasis(np.frombuffer(dh_bytes, np.float64).reshape(n, 4).copy(), cols)


def lumped_parameters(masses, coms, columns=None) -> np.ndarray:
    """The true theta_g of an arm, [m_i, m_i c_i] per link (optionally only ``columns``)."""
    m = np.asarray(masses, np.float64).reshape(-1)
    c = np.asarray(coms, np.float64).reshape(m.size, 3)
    theta = np.concatenate([np.concatenate([[mi], mi * ci]) for mi, ci in zip(m, c)])
    return theta if columns is None else theta[np.asarray(columns)]


__all__ = ["PER_LINK", "PotentialBasis", "basis_columns", "dh_potential_basis", "full_basis", "lumped_parameters",
           "select_columns"]
