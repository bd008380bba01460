"""Named random streams: a stable name hash, and no two streams of different seeds, names or
indices that share a key, a numpy generator or an integer seed."""
from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest

from pkd_jax.core.streams import name_hash, stream_entropy, stream_key, stream_rng, stream_seed


def test_the_name_hash_is_the_first_four_bytes_of_sha256():
    # SHA-256("abc") = ba7816bf 8f01cfea ...; little endian: 0xbf1678ba
    assert name_hash("abc") == 0xBF1678BA
    with pytest.raises(ValueError, match="non-empty name"):
        name_hash("")


def test_no_two_streams_of_different_seeds_names_or_indices_coincide():
    names = ("recorded grid", "random rows", "random rows noise", "spacefill", "planner bootstrap")
    triples = [(s, n, i) for s, n, i in itertools.product(range(6), names, range(4))]
    keys = {tuple(np.asarray(jax.random.key_data(stream_key(s, n, i))).tolist()) for s, n, i in triples}
    plain = {tuple(np.asarray(jax.random.key_data(jax.random.PRNGKey(s))).tolist()) for s in range(64)}
    assert len(keys) == len(triples) and not keys & plain       # nor the key of any small plain seed
    draws = {tuple(stream_rng(s, n, i).integers(0, 2 ** 62, 2).tolist()) for s, n, i in triples}
    assert len(draws) == len(triples)
    assert len({stream_seed(s, n, i) for s, n, i in triples}) == len(triples)


def test_a_stream_is_the_master_key_folded_with_its_name_then_its_indices():
    k = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(5), name_hash("x")), 3)
    np.testing.assert_array_equal(jax.random.key_data(stream_key(5, "x", 3)), jax.random.key_data(k))
    assert stream_entropy(5, "x", 3) == [name_hash("x"), 5, 3]
    assert 0 <= stream_seed(5, "x", 3) < 2 ** 31
    with pytest.raises(ValueError, match="indices"):
        stream_key(0, "x", -1)
