"""The simulated data of the data-efficiency study: per seed a noisy training and validation pool,
the shared dense and test sets, all from one batched ground-truth call (:func:`pkd_jax.arms.sim.measure_sets`),
and the padded, stacked training / validation sets of all seeds x training set sizes."""
from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp

from pkd_jax.arms import sim
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.core.types import Samples
from pkd_jax.experiment.runner import stack, take
from pkd_jax.studies.data_efficiency.config import FRESH_TEST_SEED


class StudySets(NamedTuple):
    """Per seed: a noisy training pool and validation pool; shared: dense and test sets."""

    pools: list[Samples]    # seeds x (pool, n) noisy measurements, q uniform in the limits
    valids: list[Samples]   # seeds x (n_valid_max, n) noisy validation measurements
    dense: Samples          # noiseless ground truth for identifying the teacher
    test: Samples           # noiseless test set
    fresh: Samples | None = None   # noiseless fresh test set (make_study_sets' n_fresh), if asked for


def n_valid(t_s: int, frac: float, minimum: int) -> int:
    """Validation size for a training set of ``t_s`` rows: ``max(minimum, round(frac * t_s))``."""
    return max(int(minimum), int(round(frac * t_s)))


def make_study_sets(arm: sim.SimArm, key: jax.Array, seeds: int, pool: int, valid: int,
                    n_dense: int, n_test: int, noise: sim.NoiseLevels | None, n_fresh: int = 0) -> StudySets:
    """All the simulated data of a study from ONE batched ground-truth call.

    Each seed's data come from ``jax.random.fold_in(key, seed)``, so adding seeds does not
    change the data of the others. ``noise`` is added to the pools and validation sets only.
    ``n_fresh``: also the fresh test set (``FRESH_TEST_SEED``, noiseless, drawn as
    :func:`pkd_jax.arms.sim.make_samples` draws it) in the same call.
    """
    for name, v in (("seeds", seeds), ("pool", pool), ("valid", valid), ("n_dense", n_dense), ("n_test", n_test)):
        if int(v) < 1:
            raise ValueError(f"make_study_sets: {name} must be >= 1, got {v}")
    sizes = [pool, valid] * seeds + [n_dense, n_test]
    keys = [jax.random.fold_in(jax.random.fold_in(key, s), i) for s in range(seeds) for i in range(2)]
    keys += [jax.random.fold_in(key, 1_000_001), jax.random.fold_in(key, 1_000_002)]
    poses = []
    for k, n in zip(keys, sizes):
        kq, ku = jax.random.split(k)
        poses.append((sample_q(kq, n, arm.limits), sample_u(ku, n, arm.n)))
    noise_keys = [jax.random.fold_in(k, 7) if i < 2 * seeds else None for i, k in enumerate(keys)]
    if n_fresh:   # the fresh test set, drawn as sim.make_samples draws it, in the same MJX call
        kq, ku, _ = jax.random.split(jax.random.PRNGKey(FRESH_TEST_SEED), 3)
        poses.append((sample_q(kq, n_fresh, arm.limits, dtype=jnp.float32), sample_u(ku, n_fresh, arm.n, dtype=jnp.float32)))
        noise_keys.append(None)
    out = sim.measure_sets(arm, poses, noise, noise_keys)
    fresh = out.pop() if n_fresh else None
    return StudySets(out[0:2 * seeds:2], out[1:2 * seeds:2], out[-2], out[-1], fresh)


def stack_runs(pools: Sequence[Samples], valids: Sequence[Samples], t_s: Sequence[int],
               valid_frac: float, valid_min: int) -> tuple[Samples, Samples]:
    """Training and validation sets of all seeds x sizes, run r = seed * len(t_s) + i.

    Run (seed, T^s) trains on the first T^s rows of that seed's pool (nested subsets, as when
    more data are collected) and validates on the first :func:`n_valid` rows of its validation
    pool; everything is padded to the largest size with mask 0.
    """
    need = max(t_s)
    for s, p in enumerate(pools):
        if p.q.shape[0] < need:
            raise ValueError(f"T^s = {need} is larger than the pool of seed {s} ({p.q.shape[0]} samples)")
    nv = [n_valid(t, valid_frac, valid_min) for t in t_s]
    for s, v in enumerate(valids):
        if v.q.shape[0] < max(nv):
            raise ValueError(f"the validation pool of seed {s} has {v.q.shape[0]} samples, "
                             f"{max(nv)} are needed")
    sys = stack([take(p, t) for p in pools for t in t_s])
    val = stack([take(v, n) for v in valids for n in nv])
    return sys, val
