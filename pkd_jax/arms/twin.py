"""The "twin" MTM: the simulated MTM (same kinematics, gravity, joint springs and cable tendons
of ``mtm.xml``) calibrated to the real arms. Its holding torque (paper eq. 4-6):

    tau_j(q, u) = g_j(q) + eps_c,j(q) + b_j h_j(q) + (2u_j - 1) c_j d_j(q) + e_j,   e_j ~ N(0, s_j^2) per visit,

- eps_c the springs and cables of ``mtm.xml``; b_j h_j(q) a further cable load that depends on
  the OTHER joints' angles, h_j(q) = sum_{i != j} w sin(2 q_i + phi_ji) (w = sqrt(2 / (n - 1)),
  so RMS(h_j) is about 1; phases from ``np.random.default_rng(COUPLING_SEED)``): outside the
  MLSE4POL basis (gravity + per-joint polynomials of the joint's own angle). b_j (N*m) is sized
  so that the least-squares MLSE4POL fit of the twin's grid leaves the real arms' mean
  outside-the-basis RRMSE on the validation split (``coupling_amp``; per joint the better of the real
  arm's grid fit and its dVRK json PTM, :data:`pkd_jax.studies.twin.calibration.BASIS_RULES`);
- d the ideal MTM's friction magnitude (``MTM_FRICTION``, :mod:`pkd_jax.arms.friction`) scaled per
  joint by c_j, so that rms_d / rms_tau measured on the grid matches the real arms' mean;
- e the non-repeatable part: a per-visit offset of std s_j (every measured sample is one visit
  of its configuration), sized from the real grids: sqrt(2) x the RMS of the paired d beyond
  a quartic of the joint's own angle, relative to rms_tau (:func:`pkd_jax.studies.twin.calibration.visit_std`);
  recorded measurements also carry the MTM's sensor noise;
- in the drift test the static friction bound is ``static_factor_j`` * c_j d_j(q) with
  static_factor_j = 1 + 2 s_j / rms(c_j d_j): at rest the holding torque varies by e from visit
  to visit without the arm moving, so the band of static friction holds the sliding level plus
  two standard deviations of e (95 % of the visits).

Every number comes from ``twin.json`` beside this file, written by
``python sweeps/twin.py --data ../shared/data/dfnn4gcc --out OUT`` (OUT/twin.json,
copied here; :func:`pkd_jax.studies.twin.calibration.derive_twin`). Nothing is read at import time.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from pkd_jax.arms.friction import FrictionParams
from pkd_jax.arms.mtm import MTM_FRICTION, MTM_Q_STD, MTM_TAU_STD
from pkd_jax.core.files import read_json

COUPLING_SEED = 15
COUPLING_FREQ = 2.0
"""h_j's phases come from ``np.random.default_rng(COUPLING_SEED)``; its frequency in rad^-1."""
STATIC_SIGMAS = 2.0
"""The drift test's static band: the sliding level plus this many std of the per-visit part."""


def twin_json_path() -> Path:
    return Path(__file__).resolve().parent / "models" / "twin.json"


def constants(path: str | Path | None = None) -> dict:
    """The committed calibration (``twin.json``): friction_scale, visit_std, rms_d_true, ..."""
    path = twin_json_path() if path is None else Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"the twin's calibration is missing: {path} (run sweeps/twin.py)")
    c = read_json(path)
    for k in ("friction_scale", "coupling_amp", "visit_std", "rms_d_true"):
        v = np.asarray(c.get(k, []), np.float64)
        if v.shape != (6,) or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise ValueError(f"{path}: {k} must be 6 finite values >= 0, got {c.get(k)}")
    return c


class Coupling(NamedTuple):
    """The multi-joint cable term b_j h_j(q): amp (n,) b in N*m, w (n, n), phi (n, n) rad."""

    amp: object
    w: object
    phi: object


def coupling_shape(n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """(w, phi) of h (module docstring): w = sqrt(2 / (n - 1)) off the diagonal, 0 on it."""
    phi = np.random.default_rng(COUPLING_SEED).uniform(0.0, 2 * np.pi, (n, n))
    w = np.full((n, n), np.sqrt(2.0 / (n - 1)))
    np.fill_diagonal(w, 0.0)
    return w, phi


def coupled_torque(q, cp: Coupling, xp=jnp):
    """(..., n) b_j h_j(q) of configurations q (..., n)."""
    s = xp.sin(COUPLING_FREQ * q[..., None, :] + cp.phi)
    return cp.amp * (cp.w * s).sum(-1)


def coupling(c: dict) -> Coupling:
    w, phi = coupling_shape(len(c["coupling_amp"]))
    return Coupling(np.asarray(c["coupling_amp"], np.float64), w, phi)


def friction(c: dict) -> FrictionParams:
    """MTM_FRICTION with f0 and mu scaled by friction_scale (d scales by c_j exactly)."""
    k = np.asarray(c["friction_scale"], np.float64)
    return MTM_FRICTION._replace(f0=MTM_FRICTION.f0 * k, mu=MTM_FRICTION.mu * k)


def noise(c: dict) -> tuple[tuple, tuple]:
    """(q_std, tau_std) of a measurement: the MTM's sensor noise, tau also the per-visit part."""
    tau = np.sqrt(np.asarray(MTM_TAU_STD) ** 2 + np.asarray(c["visit_std"]) ** 2)
    return tuple(MTM_Q_STD), tuple(float(x) for x in tau)


def static_factor(c: dict) -> tuple[float, ...]:
    """Per joint 1 + STATIC_SIGMAS s_j / rms(c_j d_j) (module docstring)."""
    s, d = np.asarray(c["visit_std"]), np.maximum(np.asarray(c["rms_d_true"]), 1e-9)
    return tuple(float(x) for x in 1 + STATIC_SIGMAS * s / d)


def source(c: dict) -> str:
    return f"pkd_jax/arms/models/twin.json ({c.get('derived_by', '?')}, commit {c.get('commit', '?')})"


__all__ = ["COUPLING_FREQ", "COUPLING_SEED", "Coupling", "STATIC_SIGMAS", "constants", "coupled_torque", "coupling",
           "coupling_shape", "friction", "noise", "source", "static_factor", "twin_json_path"]
