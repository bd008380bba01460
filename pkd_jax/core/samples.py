"""Data sets as values: the helpers every layer uses on :class:`pkd_jax.core.types.Samples`
(padding to a common size with mask 0, stacking along a run axis, taking rows, joining sets).
Padding rows copy row 0, so every value stays finite, and weigh nothing (mask 0) in the losses,
metrics and statistics."""
from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.types import Samples


def pad(s: Samples, n: int) -> Samples:
    """Pad a data set to ``n`` rows with mask 0 (rows copy row 0, so every value stays finite);
    a per-joint mask gets rows of zeros."""
    m = int(s.q.shape[0])
    if n < m:
        raise ValueError(f"pad: cannot pad {m} rows down to {n}")
    idx = jnp.concatenate([jnp.arange(m), jnp.zeros((n - m,), jnp.int32)])
    mask = jnp.concatenate([s.mask, jnp.zeros((n - m,) + tuple(s.mask.shape[1:]), s.mask.dtype)])
    return Samples(s.q[idx], s.u[idx], s.tau[idx], mask)


def stack(sets: Sequence[Samples]) -> Samples:
    """Stack data sets along a new leading axis (padding each to the largest first)."""
    n = max(int(s.q.shape[0]) for s in sets)
    return Samples(*(jnp.stack(a) for a in zip(*(pad(s, n) for s in sets))))


def repeat(s: Samples, members: int) -> Samples:
    """The same data set for every member: a new leading axis of ``members`` (a broadcast, no copy)."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (members,) + x.shape), s)


def take(s: Samples, n: int) -> Samples:
    """The first ``n`` rows; ValueError if the set has fewer."""
    if n > s.q.shape[0]:
        raise ValueError(f"asked for {n} rows of a set of {s.q.shape[0]}")
    return Samples(*(a[:n] for a in s))


def rows(s: Samples, idx) -> Samples:
    """The rows ``idx`` (an index array) of a data set, in that order."""
    idx = np.asarray(idx)
    return Samples(*(jnp.asarray(np.asarray(x)[idx]) for x in s))


def concat(*sets: Samples) -> Samples:
    """Data sets joined row-wise, in order."""
    return Samples(*(jnp.concatenate(a) for a in zip(*sets)))


__all__ = ["concat", "pad", "repeat", "rows", "stack", "take"]
