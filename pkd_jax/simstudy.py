"""Building blocks of the simulated data-efficiency study (paper Sec. IV-B, Fig. 4).

Data flow, one way: simulated arm (:mod:`pkd_jax.sim`) -> ground-truth sets (one batched MJX
call) -> best least-squares teacher -> perturbed teachers of a stated bias -> padded, stacked
training / validation sets of all seeds x training set sizes -> one vmapped training call
(:func:`pkd_jax.sweep.train_many`).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax import sim
from pkd_jax.metrics import rrmse
from pkd_jax.sampling import sample_q, sample_u
from pkd_jax.sweep import stack, take
from pkd_jax.teacher import PTMParams, psi_mtm, ptm_predict
from pkd_jax.types import Samples


class StudySets(NamedTuple):
    """Per seed: a noisy training pool and validation pool; shared: dense and test sets."""

    pools: list[Samples]    # seeds x (pool, n) noisy measurements, q uniform in the limits
    valids: list[Samples]   # seeds x (n_valid_max, n) noisy validation measurements
    dense: Samples          # noiseless ground truth for identifying the teacher
    test: Samples           # noiseless test set


def n_valid(t_s: int, frac: float, minimum: int) -> int:
    """Validation size for a training set of ``t_s`` rows: ``max(minimum, round(frac * t_s))``."""
    return max(int(minimum), int(round(frac * t_s)))


def make_study_sets(arm: sim.SimArm, key: jax.Array, seeds: int, pool: int, valid: int,
                    n_dense: int, n_test: int, noise: sim.NoiseLevels | None) -> StudySets:
    """All the simulated data of a study from ONE batched ground-truth call.

    Each seed's data come from ``jax.random.fold_in(key, seed)``, so adding seeds does not
    change the data of the others. ``noise`` is added to the pools and validation sets only.
    """
    for name, v in (("seeds", seeds), ("pool", pool), ("valid", valid), ("n_dense", n_dense), ("n_test", n_test)):
        if int(v) < 1:
            raise ValueError(f"make_study_sets: {name} must be >= 1, got {v}")
    sizes = [pool, valid] * seeds + [n_dense, n_test]
    keys = [jax.random.fold_in(jax.random.fold_in(key, s), i) for s in range(seeds) for i in range(2)]
    keys += [jax.random.fold_in(key, 1_000_001), jax.random.fold_in(key, 1_000_002)]
    qs, us = [], []
    for k, n in zip(keys, sizes):
        kq, ku = jax.random.split(k)
        qs.append(sample_q(kq, n, arm.limits))
        us.append(sample_u(ku, n, arm.n))
    tau = np.asarray(sim.holding_torque(arm, jnp.concatenate(qs), jnp.concatenate(us)), np.float32)
    out, start = [], 0
    for i, (k, n, q, u) in enumerate(zip(keys, sizes, qs, us)):
        t = jnp.asarray(tau[start:start + n])
        start += n
        if noise is not None and i < 2 * seeds:
            q, t = sim.add_noise(jax.random.fold_in(k, 7), q, t, noise.q_std, noise.tau_std)
        out.append(Samples(q, u, t, jnp.ones((n,), jnp.float32)))
    return StudySets(out[0:2 * seeds:2], out[1:2 * seeds:2], out[-2], out[-1])


def avg_rrmse(theta: PTMParams, s: Samples, psi=psi_mtm) -> float:
    """Average over joints of the teacher's RRMSE on a set (a fraction, not percent);
    ``psi``: the teacher's potential basis (default the MTM's)."""
    return float(np.mean(np.asarray(rrmse(ptm_predict(theta, s.q, s.u, psi), s.tau, s.mask))))


def perturb(theta: PTMParams, scale: float, key: jax.Array) -> PTMParams:
    """theta * (1 + scale * z), z ~ N(0, 1) per parameter, fixed by ``key``."""
    leaves, tree = jax.tree.flatten(theta)
    ks = jax.random.split(key, len(leaves))
    z = [jax.random.normal(k, jnp.shape(x)) for k, x in zip(ks, leaves)]
    return jax.tree.unflatten(tree, [x * (1.0 + scale * zi) for x, zi in zip(leaves, z)])


def teacher_of_bias(theta: PTMParams, target: float, ref: Samples, key: jax.Array,
                    max_scale: float = 20.0, iters: int = 40, psi=psi_mtm) -> tuple[PTMParams, float, float]:
    """Perturb ``theta`` (:func:`perturb`) with the scale found by bisection so that its avg
    RRMSE on ``ref`` equals ``target`` (fraction). Returns (theta', scale, achieved RRMSE).

    If ``theta`` itself is already worse than the target, it is returned unperturbed (scale 0).
    """
    if not 0 < target:
        raise ValueError(f"teacher_of_bias: target RRMSE must be > 0, got {target}")
    base = avg_rrmse(theta, ref, psi)
    if base >= target:
        return theta, 0.0, base
    lo, hi = 0.0, max_scale
    if avg_rrmse(perturb(theta, hi, key), ref, psi) < target:
        raise ValueError(f"teacher_of_bias: a perturbation of scale {max_scale} does not reach "
                         f"RRMSE {target:.3f}")
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if avg_rrmse(perturb(theta, mid, key), ref, psi) < target:
            lo = mid
        else:
            hi = mid
    th = perturb(theta, hi, key)
    return th, hi, avg_rrmse(th, ref, psi)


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
