"""Pytrees shared by every module (NamedTuples are pytrees; no registration needed)."""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Samples(NamedTuple):
    """One data set of static holding torques.

    q:    (N, n) joint positions, radians (metres for prismatic joints)
    u:    (N, n) direction of each joint's last motion, 1 positive / 0 negative (paper eq. 5)
    tau:  (N, n) holding torques, N*m
    mask: (N,)   1 for a real row, 0 for padding (so sets of different sizes stack and vmap)

    Stacking many along a new leading axis gives the batch that ``vmap`` eats.
    """

    q: jnp.ndarray
    u: jnp.ndarray
    tau: jnp.ndarray
    mask: jnp.ndarray

    @property
    def n(self) -> int:
        return int(np.asarray(self.mask).sum())


class JointLimits(NamedTuple):
    """Box limits per joint plus one optional linear coupling limit (radians).

    The dVRK MTM also bounds q[i] + q[j] for (i, j) = ``coupling`` (joints 2 and 3, zero based
    (1, 2)), within [coupling_lower, coupling_upper]. ``coupling`` is None when there is none.
    """

    lower: np.ndarray
    upper: np.ndarray
    coupling: tuple[int, int] | None = None
    coupling_lower: float = -np.inf
    coupling_upper: float = np.inf
