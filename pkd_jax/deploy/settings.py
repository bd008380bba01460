"""Settings of the gravity compensation controller (paper eq. 22-23): dead band, saturation,
friction compensation ratio and safe torque limits per joint, read from a dVRK json or
defaulted. Plain numpy: the deployed predictor (:mod:`pkd_jax.deploy.numpy_model`) and the JAX
controller (:mod:`pkd_jax.deploy.controller`) share them.

Units. ``dq`` is the paper's: the change of joint position since the last control tick
(rad per tick), NOT a velocity. The dVRK json names its settings as velocities
(``db_vel_vec``, ``sat_vec_vec`` in rad/s, used by the dVRK C++ controller on the measured
joint velocity); :func:`settings_from_dvrk` converts them to rad per tick with the control
period (dq_db = db_vel * period), so that xi(q_k - q_{k-1}) equals the dVRK ramp evaluated at
the finite-difference velocity (q_k - q_{k-1}) / period.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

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

    dq_db: np.ndarray
    dq_sat: np.ndarray
    alpha: np.ndarray
    tau_lower: np.ndarray
    tau_upper: np.ndarray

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
    pad = lambda x: np.concatenate([np.asarray(x), np.repeat(np.asarray(x)[-1:], n - base.n)])
    return check_settings(GCSettings(*(pad(x) for x in base))), defaulted


def with_limits(s: GCSettings, lower, upper) -> GCSettings:
    """The same settings with other safe torque limits (N*m)."""
    n = s.n
    return check_settings(s._replace(tau_lower=np.broadcast_to(np.asarray(lower, np.float64), (n,)).copy(),
                                     tau_upper=np.broadcast_to(np.asarray(upper, np.float64), (n,)).copy()))


__all__ = ["CONTROL_PERIOD", "DVRK_DEFAULTS", "FIELDS", "GCSettings", "check_settings", "default_settings",
           "make_settings", "settings_from_dvrk", "with_limits"]
