"""The dVRK console's MTM gravity compensation of a gc json, as it runs on the arm.

The console (jhu-dvrk/sawIntuitiveResearchKit, ``robGravityCompensationMTM::compute``) does not
evaluate eq. 20 in a known direction u. It blends the json's two parameter vectors by the
measured joint velocity and then clamps every joint:

    tau = w(dq) * Y(q) theta_pos + (1 - w(dq)) * Y(q) theta_neg,     tau_j <- clamp(tau_j)

Y(q) the eq. 20 regressor (the gravity columns shared, so Y theta_pos = g dpsi/dq theta_g +
P(q; theta_pos)). The weight w per joint:

- version 2 (``fric_comp_ratio_vec`` r, ``db_vel_vec`` db, ``sat_vec_vec`` sat), tested in this
  order: dq >= sat -> 0.5 + 0.5 r; dq <= -sat -> 0.5 - 0.5 r; |dq| <= db -> 0.5; db < dq < sat
  -> 0.5 + 0.5 r (dq - db) / (sat - db); else (-sat < dq < -db) -> 0.5 - 0.5 r (-dq - db) /
  (sat - db). So w - 0.5 = xi / 2 with xi the paper's eq. 22 on velocities, and the output is
  eq. 23, tau_c + xi tau_d;
- version 1 (``beta_vel_amplitude`` A): dq < -A -> 0, else 0.5 + sin(dq pi / (2 A)) / 2. The
  source first sets 1 for dq > A and then, not in an else branch, overwrites it with the sine
  unless dq < -A; so above A the sine goes on (dq = 2 A gives 0.5, dq = 3 A gives 0), and
  :func:`weight` computes what the source computes;
- the clamp per joint: tau > upper -> upper, else tau < lower -> lower
  (``safe_upper_torque_limit`` / ``safe_lower_torque_limit``).

At rest (dq = 0) both versions give w = 0.5: the console applies the mean of the two
polynomials, clamped, the controller's eq. 23 with xi = 0.

Units. ``dq`` is the joint velocity in rad/s, what the console reads from the arm
(``prmStateJoint::Velocity``), and the json's thresholds are in rad/s; the controller of
:mod:`pkd_jax.deploy.controller` instead takes rad per control tick
(:mod:`pkd_jax.deploy.settings`). q in rad, torques in N*m.

Numpy only (no JAX in the import closure). The parameters are those of
:func:`pkd_jax.teacher.mlse4pol.from_dvrk_json` (any arrays of its shapes); the json's settings
are read with :func:`pkd_jax.deploy.settings.settings_from_dvrk` (at a period of 1 s, so that
its thresholds stay in rad/s).
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from pkd_jax.core.constants import GRAVITY
from pkd_jax.deploy.settings import settings_from_dvrk
from pkd_jax.teacher.mtm_basis import N_GRAVITY, psi_mtm

DOF = 6
VERSIONS = (1, 2)
LIMIT_FIELDS = ("safe_lower_torque_limit", "safe_upper_torque_limit")
V2_FIELDS = ("db_vel_vec", "sat_vec_vec", "fric_comp_ratio_vec")
V1_FIELD = "beta_vel_amplitude"
MODES = ("eq20", "rest", "moving")
"""The ways :func:`mode_velocity` poses a test row to the console: ``eq20`` the json in the
row's direction u (no blend, what eq. 20 measures), ``rest`` dq = 0, ``moving`` dq at the
json's saturation velocity in the row's direction."""
_CSTEP = 1e-20   # complex-step size: exact first derivatives of psi


class Console(NamedTuple):
    """One gc json as the console loads it (arrays per joint, the MTM's 6).

    version:   1 or 2 (the json's ``version``)
    theta_g:   (10,) gravity parameters; theta_pos, theta_neg: (6, 5) polynomials, constant first
    lower, upper: (6,) safe torque limits, N*m
    db_vel, sat_vel, ratio: (6,) version 2's dead band and saturation (rad/s) and friction
        compensation ratio (None for version 1)
    beta_amp:  (6,) version 1's velocity amplitude A (rad/s; None for version 2)
    """

    version: int
    theta_g: np.ndarray
    theta_pos: np.ndarray
    theta_neg: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    db_vel: np.ndarray | None = None
    sat_vel: np.ndarray | None = None
    ratio: np.ndarray | None = None
    beta_amp: np.ndarray | None = None

    @property
    def saturation(self) -> np.ndarray:
        """(6,) the velocity (rad/s) from which the blend stops changing: sat_vel (version 2),
        A (version 1: w = 1 at dq = A, 0 at -A)."""
        return self.sat_vel if self.version == 2 else self.beta_amp


def _vector(gc: Mapping, field: str, where: str) -> np.ndarray:
    if field not in gc or gc[field] is None or (isinstance(gc[field], list) and not gc[field]):
        raise ValueError(f"{where}: missing field 'GC_controller.{field}' (the console refuses the json)")
    try:
        a = np.asarray(gc[field], np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: 'GC_controller.{field}' must be a list of numbers") from None
    if a.ndim != 1 or a.size < DOF or not np.all(np.isfinite(a[:DOF])):
        raise ValueError(f"{where}: 'GC_controller.{field}' must hold at least {DOF} finite numbers, got {gc[field]!r}")
    return a[:DOF]


def json_version(d: Mapping, where: str = "gc json") -> int:
    """The ``version`` of a gc json as the console reads it: the text as a number, truncated to
    an integer ("2.0" -> 2, as ``(int)std::stod``)."""
    v = d.get("version") if isinstance(d, Mapping) else None
    try:
        version = float(str(v))
    except ValueError:
        raise ValueError(f"{where}: 'version' is {v!r}, not a number") from None
    if not np.isfinite(version) or int(version) not in VERSIONS:
        raise ValueError(f"{where}: 'version' is {v!r}; the console runs versions {VERSIONS}")
    return int(version)


def make_console(theta, d: Mapping, where: str = "gc json", limits=None) -> Console:
    """The :class:`Console` of a gc json: ``theta`` its parameters (theta_g, theta_pos, theta_neg),
    e.g. :func:`pkd_jax.teacher.mlse4pol.from_dvrk_json` of the file, ``d`` the parsed json (its
    ``version`` and ``GC_controller`` settings). ``limits``: (lower, upper) to use instead of the
    json's safe torque limits. Raises ValueError naming the field where the console would refuse
    the json (a missing field of its version) or a value is malformed."""
    version = json_version(d, where)
    gc = d.get("GC_controller")
    if not isinstance(gc, Mapping):
        raise ValueError(f"{where}: missing field 'GC_controller'")
    tg, tp, tn = (np.asarray(t, np.float64) for t in theta)
    if tg.shape != (N_GRAVITY,) or tp.shape != (DOF, 5) or tn.shape != (DOF, 5):
        raise ValueError(f"{where}: theta must be ({N_GRAVITY},), ({DOF}, 5), ({DOF}, 5); got {tg.shape}, {tp.shape}, "
                         f"{tn.shape}")
    if limits is None:
        lo, hi = (_vector(gc, f, where) for f in LIMIT_FIELDS)
    else:
        lo, hi = (np.broadcast_to(np.asarray(x, np.float64), (DOF,)).copy() for x in limits)
    if version == 2:
        for f in V2_FIELDS:
            _vector(gc, f, where)
        s, _ = settings_from_dvrk({f: gc[f] for f in V2_FIELDS}, DOF, period=1.0)
        return Console(2, tg, tp, tn, lo, hi, s.dq_db, s.dq_sat, s.alpha)
    amp = _vector(gc, V1_FIELD, where)
    if np.any(amp <= 0):
        raise ValueError(f"{where}: 'GC_controller.{V1_FIELD}' must be > 0 per joint, got {amp.tolist()}")
    return Console(1, tg, tp, tn, lo, hi, beta_amp=amp)


def weight(c: Console, dq) -> np.ndarray:
    """(..., 6) the console's weight w of theta_pos per joint for joint velocities dq (..., 6),
    rad/s (version 2's alpha, version 1's beta, in the source's branch order; module docstring)."""
    dq = np.asarray(dq, np.float64)
    if c.version == 2:
        db, sat, r = c.db_vel, c.sat_vel, c.ratio
        ramp_pos = 0.5 * r * (dq - db) / (sat - db) + 0.5
        ramp_neg = -0.5 * r * (-dq - db) / (sat - db) + 0.5
        return np.select([dq >= sat, dq <= -sat, (dq <= db) & (dq >= -db), (dq > db) & (dq < sat)],
                         [0.5 + 0.5 * r, 0.5 - 0.5 * r, 0.5, ramp_pos], ramp_neg)
    a = c.beta_amp
    return np.where(dq < -a, 0.0, 0.5 + np.sin(dq * np.pi / (2.0 * a)) / 2.0)


def limit(c: Console, tau) -> np.ndarray:
    """The console's clamp per joint: above upper -> upper, else below lower -> lower."""
    tau = np.asarray(tau, np.float64)
    return np.where(tau > c.upper, c.upper, np.where(tau < c.lower, c.lower, tau))


def clamped(c: Console, tau) -> np.ndarray:
    """(..., 6) bool: the entries of tau that :func:`limit` changes."""
    tau = np.asarray(tau, np.float64)
    return (tau > c.upper) | (tau < c.lower)


def gravity_torque(theta_g, q) -> np.ndarray:
    """(N, 6) g dpsi/dq(q) theta_g, the gravity columns of the console's regressor, for poses q
    (N, 6) rad (the MTM basis :func:`pkd_jax.teacher.mtm_basis.psi_mtm`, its derivative by the
    complex step, exact to rounding)."""
    q = np.atleast_2d(np.asarray(q, np.float64))
    tg = np.asarray(theta_g, np.float64)
    out = np.empty(q.shape)
    for j in range(q.shape[1]):
        z = q.T.astype(np.complex128)
        z[j] += 1j * _CSTEP
        out[:, j] = (psi_mtm(z, np).imag / _CSTEP).T @ tg
    return GRAVITY * out


def directions(c: Console, q) -> tuple[np.ndarray, np.ndarray]:
    """(Y theta_pos, Y theta_neg), each (N, 6) N*m: the json's eq. 20 after positive and after
    negative motion at poses q (N, 6)."""
    q = np.atleast_2d(np.asarray(q, np.float64))
    tg = gravity_torque(c.theta_g, q)
    v = q[..., None] ** np.arange(c.theta_pos.shape[1])
    return tg + np.einsum("njk,jk->nj", v, c.theta_pos), tg + np.einsum("njk,jk->nj", v, c.theta_neg)


def blend(c: Console, tau_pos, tau_neg, dq, clamp: bool = True) -> np.ndarray:
    """The console's output for given holding torques of the two directions: w(dq) tau_pos +
    (1 - w(dq)) tau_neg, clamped (``clamp``). Applied to a learned model's (tau+, tau-) it is what
    the console would do running that model (version 2: the controller's eq. 23 on velocities)."""
    w = weight(c, dq)
    tau = w * np.asarray(tau_pos, np.float64) + (1.0 - w) * np.asarray(tau_neg, np.float64)
    return limit(c, tau) if clamp else tau


def compute(c: Console, q, dq, clamp: bool = True) -> np.ndarray:
    """(N, 6) ``robGravityCompensationMTM::compute`` over a batch: poses q (N, 6) rad, joint
    velocities dq (N, 6) rad/s -> the joint torques (N*m) the console applies."""
    q = np.atleast_2d(np.asarray(q, np.float64))
    dq = np.broadcast_to(np.asarray(dq, np.float64), q.shape)
    if q.shape[-1] != DOF or not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
        raise ValueError(f"console.compute: q and dq must be finite (N, {DOF}) arrays, got {q.shape}")
    return blend(c, *directions(c, q), dq, clamp)


def mode_velocity(c: Console, mode: str, u) -> np.ndarray | None:
    """dq (N, 6) rad/s of a test row with direction u (N, 6) in {0, 1} (1: after positive motion)
    for a scoring ``mode`` (:data:`MODES`): ``rest`` 0, ``moving`` the saturation velocity
    (:attr:`Console.saturation`) signed by u; None for ``eq20`` (no blend: the row's direction)."""
    if mode not in MODES:
        raise ValueError(f"console: mode must be one of {MODES}, got {mode!r}")
    u = np.asarray(u, np.float64)
    if mode == "eq20":
        return None
    if mode == "rest":
        return np.zeros(u.shape)
    return np.where(u > 0.5, 1.0, -1.0) * c.saturation


def mode_output(c: Console, mode: str, tau_pos, tau_neg, u, clamp: bool = True) -> np.ndarray:
    """The console's output of (tau_pos, tau_neg) for a test row of direction u in ``mode``:
    ``eq20`` the direction's torque (u tau_pos + (1 - u) tau_neg) clamped, else :func:`blend` at
    :func:`mode_velocity`."""
    dq = mode_velocity(c, mode, u)
    if dq is None:
        u = np.asarray(u, np.float64)
        tau = u * np.asarray(tau_pos, np.float64) + (1 - u) * np.asarray(tau_neg, np.float64)
        return limit(c, tau) if clamp else tau
    return blend(c, tau_pos, tau_neg, dq, clamp)


__all__ = ["Console", "DOF", "LIMIT_FIELDS", "MODES", "V1_FIELD", "V2_FIELDS", "VERSIONS", "blend", "clamped",
           "compute", "directions", "gravity_torque", "json_version", "limit", "make_console", "mode_output",
           "mode_velocity", "weight"]
