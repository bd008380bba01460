"""Pytrees shared by every module (NamedTuples are pytrees; no registration needed), and the
width of the input encoding. Plain numpy, so that the deployed numpy predictor uses the same
containers as the JAX code without importing JAX."""
from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    import jax.numpy as jnp


class Samples(NamedTuple):
    """One data set of static holding torques.

    q:    (N, n) joint positions, radians (metres for prismatic joints)
    u:    (N, n) direction of each joint's last motion, 1 positive / 0 negative (paper eq. 5)
    tau:  (N, n) holding torques, N*m
    mask: (N,)   1 for a real row, 0 for padding (so sets of different sizes stack and vmap);
          or (N, n), a per-joint mask: 1 where joint j's torque of row i counts. Recordings
          where only some joints' directions are known (the dVRK tool's sweeps:
          :mod:`pkd_jax.recordings.dvrk_session`) carry one, so that the loss and the
          metrics count a joint's torque only where its u is known. A mask has the rank of
          ``tau`` (per joint) or one less (per row); :func:`row_mask` reduces either to rows.

    Stacking many along a new leading axis gives the batch that ``vmap`` eats.
    """

    q: jnp.ndarray
    u: jnp.ndarray
    tau: jnp.ndarray
    mask: jnp.ndarray

    @property
    def n(self) -> int:
        """Rows with mask 1 (for a per-joint mask: rows where any joint counts)."""
        return int(np.asarray(row_mask(self.mask, np.ndim(self.q))).sum())

    @property
    def per_joint(self) -> bool:
        """True for a per-joint (N, n) mask."""
        return bool(np.ndim(self.mask) == np.ndim(self.q))


def row_mask(mask, rank: int, xp=np):
    """The row mask (..., N) of a mask of either kind, for data of ``rank`` (the rank of q):
    a per-joint mask (same rank) -> 1 where any joint counts; a row mask unchanged."""
    return mask.max(-1) if mask.ndim == rank else mask


def joint_mask(mask, rank: int):
    """A mask of either kind as weights that broadcast against (..., N, n) data of ``rank``:
    a per-joint mask unchanged, a row mask with a trailing axis."""
    return mask if mask.ndim == rank else mask[..., None]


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


Layer = tuple[Any, Any]
"""One dense layer (W, b): W (fan_in, fan_out), b (fan_out,)."""
MLP = list[Layer]


class DualNet(NamedTuple):
    """Two MLPs: ``pos`` predicts the torque after positive motion, ``neg`` after negative."""

    pos: MLP
    neg: MLP


class PotentialNet(NamedTuple):
    """Parameters of a potential net (a pytree; a leading member axis under vmap)."""

    potential: MLP   # V: encoded, normalised q -> scalar (softplus hidden layers)
    direction: MLP   # d: -> n, half of tau+ - tau- (ReLU hidden layers, as eq. 15)
    free: MLP        # f: -> n, the unconstrained part; [] for the "potential" architecture

    @property
    def architecture(self) -> str:
        """"potential+free" with a free part, else "potential"."""
        return "potential+free" if len(self.free) else "potential"


class GravityNet(NamedTuple):
    """Parameters of a gravity + friction net (:mod:`pkd_jax.core.gravity`; a pytree, a leading
    member axis under vmap)."""

    gravity: MLP     # g: encoded, normalised q -> n, the configuration part tau_c (ReLU, eq. 15)
    friction: MLP    # f: per joint k, its own encoded angle -> 1; layers (W (n, m, k), b (n, k))

    @property
    def architecture(self) -> str:
        return "gravity+friction"


class Stats(NamedTuple):
    """mu, sigma of the encoded inputs (eq. 11-12) and of the torques (eq. 13-14)."""

    mu_in: jnp.ndarray
    sigma_in: jnp.ndarray
    mu_out: jnp.ndarray
    sigma_out: jnp.ndarray


def revolute_mask(revolute: Sequence[bool]) -> np.ndarray:
    """The per-joint revolute flags as a boolean array (ValueError if empty)."""
    m = np.asarray(revolute, dtype=bool).reshape(-1)
    if m.size == 0:
        raise ValueError("revolute mask is empty")
    return m


def encoded_dim(revolute: Sequence[bool]) -> int:
    """Width of the encoding Phi(q) (eq. 9-10): 2 per revolute joint, 1 per prismatic joint."""
    m = revolute_mask(revolute)
    return int(2 * m.sum() + (~m).sum())
