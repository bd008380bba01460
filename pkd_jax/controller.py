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

Units. ``dq`` is the paper's: the change of joint position since the last control tick
(rad per tick), NOT a velocity. The dVRK json names its settings as velocities
(``db_vel_vec``, ``sat_vec_vec`` in rad/s, used by the dVRK C++ controller on the measured
joint velocity); :func:`settings_from_dvrk` converts them to rad per tick with the control
period (dq_db = db_vel * period), so that xi(q_k - q_{k-1}) equals the dVRK ramp evaluated at
the finite-difference velocity (q_k - q_{k-1}) / period.

Normalised vs N*m form. f_n^-1(a) = a * sigma_out + mu_out is affine with the same map for
both nets, so f_n^-1((a+ + a-)/2 + xi (a+ - a-)/2) = (tau+ + tau-)/2 + xi (tau+ - tau-)/2:
the mean mu_out cancels in the difference. Working on the N*m outputs of
:func:`pkd_jax.model.predict_both` or :func:`pkd_jax.teacher.ptm_both` is therefore the same
as the paper's normalised form (:func:`command_normalised`; tested). The same policy serves
the PTM and any learner.

Bad input. Called with concrete arrays, :func:`command` raises ValueError for NaN / inf in
tau+, tau- or dq. Under ``jit`` / ``vmap`` (tracers, no raising possible) a non-finite dq
counts as "no motion" (xi = 0) and a non-finite torque is replaced by the clamp of 0 to the
safe limits, so the output is never NaN.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from pkd_jax.jaxutil import is_tracer
from pkd_jax.model import predict_both
from pkd_jax.nets import DualNet
from pkd_jax.normalisation import Stats, denormalise_out
from pkd_jax.teacher import PTMParams, ptm_both

CONTROL_PERIOD = 0.002  # s, the dVRK's 500 Hz loop

# Defaults where a dVRK json lacks the controller fields. The dead band, saturation and ratio
# are the values of the version-2 gc json of MTML_34863 (../shared/data), the only arm here
# that has them; the torque limits are the +-1 N*m of MTML_41878's json (MTML_34863's limits
# are fitted to that arm's own gravity torques and would clip another arm's).
DVRK_DEFAULTS = {
    "db_vel_vec": (0.02, 0.02, 0.02, 0.01, 0.008, 0.008),          # rad/s
    "sat_vec_vec": (0.4, 0.2, 0.2, 0.4, 0.4, 0.2),                 # rad/s
    "fric_comp_ratio_vec": (0.8, 0.8, 0.8, 0.4, 0.6, 0.6),         # alpha, 1
    "safe_lower_torque_limit": (-1.0,) * 6,                       # N*m
    "safe_upper_torque_limit": (1.0,) * 6,                        # N*m
}
FIELDS = tuple(DVRK_DEFAULTS)


class GCSettings(NamedTuple):
    """Controller settings, one entry per joint (arrays of shape (n,)).

    dq_db:     dead band of |dq|, rad per control tick (paper dq_db)
    dq_sat:    |dq| from which the full friction compensation applies, rad per tick (dq_s)
    alpha:     friction compensation ratio in [0, 1] (alpha_i of eq. 22)
    tau_lower: safe lower torque limit, N*m
    tau_upper: safe upper torque limit, N*m
    """

    dq_db: jnp.ndarray
    dq_sat: jnp.ndarray
    alpha: jnp.ndarray
    tau_lower: jnp.ndarray
    tau_upper: jnp.ndarray

    @property
    def n(self) -> int:
        return int(np.asarray(self.dq_db).size)


def check_settings(s: GCSettings, n: int | None = None) -> GCSettings:
    """Validate a :class:`GCSettings` (host arrays); ValueError naming the bad field."""
    arrs = {}
    for f in GCSettings._fields:
        a = np.asarray(getattr(s, f), np.float64)
        if a.ndim != 1 or a.size < 1:
            raise ValueError(f"GCSettings.{f} must be a 1-d array, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"GCSettings.{f} must be finite, got {a.tolist()}")
        arrs[f] = a
    m = arrs["dq_db"].size if n is None else int(n)
    for f, a in arrs.items():
        if a.size != m:
            raise ValueError(f"GCSettings.{f} has {a.size} entries, expected {m}")
    if np.any(arrs["dq_db"] < 0):
        raise ValueError(f"GCSettings.dq_db must be >= 0, got {arrs['dq_db'].tolist()}")
    if np.any(arrs["dq_sat"] <= arrs["dq_db"]):
        raise ValueError(f"GCSettings.dq_sat must be > dq_db per joint, got dq_sat={arrs['dq_sat'].tolist()}, "
                         f"dq_db={arrs['dq_db'].tolist()}")
    if np.any((arrs["alpha"] < 0) | (arrs["alpha"] > 1)):
        raise ValueError(f"GCSettings.alpha must lie in [0, 1], got {arrs['alpha'].tolist()}")
    if np.any(arrs["tau_lower"] > arrs["tau_upper"]):
        raise ValueError(f"GCSettings.tau_lower must be <= tau_upper, got {arrs['tau_lower'].tolist()} / "
                         f"{arrs['tau_upper'].tolist()}")
    return GCSettings(**arrs)


def make_settings(db_vel, sat_vel, alpha, tau_lower, tau_upper,
                  period: float = CONTROL_PERIOD) -> GCSettings:
    """:class:`GCSettings` from velocity thresholds (rad/s) and the control period (s)."""
    if not (np.isfinite(period) and period > 0):
        raise ValueError(f"make_settings: period must be > 0 s, got {period}")
    s = GCSettings(np.asarray(db_vel, np.float64) * period, np.asarray(sat_vel, np.float64) * period,
                   np.asarray(alpha, np.float64), np.asarray(tau_lower, np.float64),
                   np.asarray(tau_upper, np.float64))
    return check_settings(s)


def settings_from_dvrk(gc: Mapping | None, n: int = 6,
                       period: float = CONTROL_PERIOD) -> tuple[GCSettings, list[str]]:
    """Settings from a dVRK json's ``GC_controller`` dict (or None) -> (settings, defaulted).

    Reads ``db_vel_vec``, ``sat_vec_vec`` (rad/s), ``fric_comp_ratio_vec``,
    ``safe_lower_torque_limit`` and ``safe_upper_torque_limit`` (N*m); the json holds 7
    entries (the 7th, the gripper, is unused) and the first ``n`` are taken. Velocities are
    converted to rad per control tick with ``period`` (s). A missing field takes its
    :data:`DVRK_DEFAULTS` value and is named in the returned list ``defaulted``. A present but
    malformed field (not a list of numbers, fewer than n entries, NaN, or inconsistent, e.g.
    saturation below the dead band) raises ValueError naming the field.
    """
    if gc is not None and not isinstance(gc, Mapping):
        raise ValueError(f"settings_from_dvrk: GC_controller must be a dict, got {type(gc).__name__}")
    if n < 1 or n > len(DVRK_DEFAULTS["db_vel_vec"]):
        raise ValueError(f"settings_from_dvrk: n must be 1..{len(DVRK_DEFAULTS['db_vel_vec'])}, got {n}")
    gc = {} if gc is None else gc
    vals, defaulted = {}, []
    for f in FIELDS:
        if f not in gc or gc[f] is None:
            vals[f] = np.asarray(DVRK_DEFAULTS[f][:n], np.float64)
            defaulted.append(f)
            continue
        try:
            a = np.asarray(gc[f], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"GC_controller.{f} must be a list of numbers, got {gc[f]!r}") from None
        if a.ndim != 1 or a.size < n:
            raise ValueError(f"GC_controller.{f} must be a list of at least {n} numbers, got shape {a.shape}")
        a = a[:n]
        if not np.all(np.isfinite(a)):
            raise ValueError(f"GC_controller.{f} contains NaN or inf: {a.tolist()}")
        vals[f] = a
    db, sat, ratio = vals["db_vel_vec"], vals["sat_vec_vec"], vals["fric_comp_ratio_vec"]
    lo, hi = vals["safe_lower_torque_limit"], vals["safe_upper_torque_limit"]
    if np.any(db < 0):
        raise ValueError(f"GC_controller.db_vel_vec must be >= 0, got {db.tolist()}")
    if np.any(sat <= db):
        raise ValueError(f"GC_controller.sat_vec_vec must exceed db_vel_vec per joint, got {sat.tolist()} "
                         f"vs {db.tolist()}")
    if np.any((ratio < 0) | (ratio > 1)):
        raise ValueError(f"GC_controller.fric_comp_ratio_vec must lie in [0, 1], got {ratio.tolist()}")
    if np.any(lo > hi):
        raise ValueError(f"GC_controller.safe_lower_torque_limit exceeds safe_upper_torque_limit: "
                         f"{lo.tolist()} vs {hi.tolist()}")
    return make_settings(db, sat, ratio, lo, hi, period), defaulted


def default_settings(n: int = 6, period: float = CONTROL_PERIOD) -> tuple[GCSettings, list[str]]:
    """The dVRK json defaults (:data:`DVRK_DEFAULTS`, the MTM's six joints) for an arm of any
    number of joints n: the first n joints' values, and for n > 6 the last (wrist) joint's value
    repeated for the joints beyond it (a simulated arm without a json of its own, e.g. an
    ``--mjcf`` arm). Returns (settings, the fields taken from the defaults: all of them)."""
    if n < 1:
        raise ValueError(f"default_settings: n must be >= 1, got {n}")
    base, defaulted = settings_from_dvrk(None, min(n, len(DVRK_DEFAULTS["db_vel_vec"])), period)
    if n <= base.n:
        return base, defaulted
    pad = lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], n - base.n)])  # noqa: E731
    return check_settings(GCSettings(*(pad(x) for x in base))), defaulted


def with_limits(s: GCSettings, lower, upper) -> GCSettings:
    """The same settings with other safe torque limits (N*m)."""
    n = s.n
    return check_settings(s._replace(tau_lower=np.broadcast_to(np.asarray(lower, np.float64), (n,)).copy(),
                                     tau_upper=np.broadcast_to(np.asarray(upper, np.float64), (n,)).copy()))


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
    "CONTROL_PERIOD", "DVRK_DEFAULTS", "GCSettings", "check_settings", "clamp", "command", "default_settings",
    "command_normalised", "make_settings", "model_command", "ptm_command", "settings_from_dvrk",
    "split", "with_limits", "xi",
]
