"""The friction-like, direction-dependent disturbance of the simulated arms (paper eq. 6).

After a motion in the positive direction friction opposed that motion, so the motor holds
eps_d+ = +d(q) more; after a negative motion eps_d- = -d(q) (``pkd_jax.arms.sim.holding_torque``).
The magnitude is smooth, depends on the joint's own angle and, through the joint load, on the
other joints:

    d_j(q) = f0_j * (1 + a_j cos(q_j - phi_j)) + mu_j * (sqrt(load_j(q)^2 + s^2) - s)

with load = g(q) + eps_c(q), the static joint load: a Coulomb part modulated along the joint's
travel plus a part proportional to a smoothed |static load|. The drift test
(:mod:`pkd_jax.arms.dynamics`) uses the same d(q) as the Coulomb friction bound of its physics.
The parameters of each arm are arm facts (``pkd_jax.arms.mtm.MTM_FRICTION``,
``pkd_jax.arms.arm7.ARM7_FRICTION``).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class FrictionParams(NamedTuple):
    """Parameters of the friction magnitude d(q), one entry per joint.

    f0:  (n,) Coulomb level, N*m (>= 0)
    a:   (n,) modulation depth along the joint's own travel, in [0, 1) so that d > 0
    phi: (n,) angle of the largest Coulomb level, rad
    mu:  (n,) load coefficient: N*m of friction per N*m of static joint load (>= 0)
    s:   smoothing of |load|, N*m (> 0)
    """

    f0: np.ndarray
    a: np.ndarray
    phi: np.ndarray
    mu: np.ndarray
    s: float = 5e-3

    @classmethod
    def zeros(cls, n: int) -> "FrictionParams":
        """No direction-dependent torque on any of n joints."""
        z = np.zeros(n)
        return cls(z, z.copy(), z.copy(), z.copy())


def check_friction(fr: FrictionParams, n: int) -> FrictionParams:
    """``fr`` as float64 arrays of n joints; ValueError naming the bad field otherwise."""
    arrs = []
    for name in ("f0", "a", "phi", "mu"):
        v = np.asarray(getattr(fr, name), dtype=np.float64).reshape(-1)
        if v.shape != (n,):
            raise ValueError(f"friction.{name} has {v.size} entries, the arm has {n} joints")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"friction.{name} must be finite, got {v}")
        arrs.append(v)
    f0, a, phi, mu = arrs
    if np.any(f0 < 0) or np.any(mu < 0):
        raise ValueError(f"friction f0 and mu must be >= 0, got f0={f0}, mu={mu}")
    if np.any(a < 0) or np.any(a >= 1):
        raise ValueError(f"friction a must lie in [0, 1) so that d(q) > 0, got {a}")
    if not (np.isfinite(fr.s) and fr.s > 0):
        raise ValueError(f"friction s must be > 0, got {fr.s}")
    return FrictionParams(f0, a, phi, mu, float(fr.s))


def as_arrays(fr: FrictionParams, dtype) -> FrictionParams:
    """The parameters as ``jnp`` arrays of ``dtype`` (s a scalar array)."""
    return FrictionParams(*(jnp.asarray(x, dtype) for x in fr))


def magnitude(fr: FrictionParams, q, load, xp=jnp):
    """d(q) (..., n) >= 0 from the configuration q and the static joint load g + eps_c (..., n)
    (module docstring; ``fr`` in q's dtype, e.g. from :func:`as_arrays`)."""
    return fr.f0 * (1 + fr.a * xp.cos(q - fr.phi)) + fr.mu * (xp.sqrt(load ** 2 + fr.s ** 2) - fr.s)


__all__ = ["FrictionParams", "as_arrays", "check_friction", "magnitude"]
