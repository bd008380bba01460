"""Named random streams: every random draw of a study comes from the stream of a (seed, name,
index...) triple, so that two draws of different purpose never share a key, whatever the seeds.

A stream is the master key ``PRNGKey(seed)`` folded with a stable 32-bit hash of its name
(:func:`name_hash`, the first four bytes of the name's SHA-256), then with each index
(``jax.random.fold_in``); numpy's generators get the entropy ``[name_hash(name), seed,
*index]`` (``numpy.random.SeedSequence``), and an API that takes one integer seed gets
:func:`stream_seed`, a 31-bit integer of the same triple. ``seed + k`` arithmetic, by contrast,
gives seed 2's first stream the key of seed 0's third.
"""
from __future__ import annotations

import hashlib

import jax
import numpy as np


def name_hash(name: str) -> int:
    """A stable 32-bit hash of a stream's name (the first four bytes of its SHA-256, little
    endian); ValueError for an empty name."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"a stream needs a non-empty name, got {name!r}")
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")


def _index(index) -> list[int]:
    out = [int(i) for i in index]
    bad = [i for i in out if not 0 <= i < 2 ** 32]
    if bad:
        raise ValueError(f"a stream's indices must be in [0, 2**32), got {bad[0]}")
    return out


def stream_key(seed: int, name: str, *index: int) -> jax.Array:
    """The JAX key of the stream ``name`` of master ``seed``, folded with each of ``index``."""
    key = jax.random.fold_in(jax.random.PRNGKey(int(seed)), name_hash(name))
    for i in _index(index):
        key = jax.random.fold_in(key, i)
    return key


def stream_entropy(seed: int, name: str, *index: int) -> list[int]:
    """The numpy entropy ``[name_hash(name), seed, *index]`` of the stream (for
    ``numpy.random.default_rng`` or any API that takes a sequence of ints as its seed)."""
    return [name_hash(name), int(seed), *_index(index)]


def stream_rng(seed: int, name: str, *index: int) -> np.random.Generator:
    """The numpy generator of the stream (:func:`stream_entropy`)."""
    return np.random.default_rng(stream_entropy(seed, name, *index))


def stream_seed(seed: int, name: str, *index: int) -> int:
    """A 31-bit integer seed of the stream, for an API that takes one integer (the first draw
    of :func:`stream_rng`)."""
    return int(stream_rng(seed, name, *index).integers(0, 2 ** 31))


__all__ = ["name_hash", "stream_entropy", "stream_key", "stream_rng", "stream_seed"]
