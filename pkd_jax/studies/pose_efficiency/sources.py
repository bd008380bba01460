"""Where a pose study's rows come from: two kinds of source with one interface.

- :class:`PoolSource`, a real arm (:func:`real_source`): the candidates are the rows of its
  ``uniform/N4`` recording (each grid configuration with the direction it was recorded in); to
  record a row is to read it. The validation and test splits are other recordings and never
  candidates.
- :class:`SimSource`, a simulated MTM (:func:`twin_source`): the grid is a real arm's grid
  pattern replayed on the twin; random, space-filling and planned rows lie anywhere inside the
  limits (planned: among ``n_candidates`` poses drawn inside the limits, each joint approached
  from the direction the planner chooses), measured by simulation with the twin's noise.

Both hold the grid in recording order, the early-stopping rows, the test splits, the json
teacher and the input digests, and answer the same questions: rows drawn at random, the
space-filling design, the candidates a planner may still choose and the rows a plan records.
The random streams are the policies' (:mod:`.policies`); a source only turns draws into rows.
"""
from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pkd_jax.arms.recorded_grid import GRID_STREAM, grid_pattern, sim_sets
from pkd_jax.arms.registry import load_named
from pkd_jax.arms.sim import measure_poses
from pkd_jax.core.samples import concat
from pkd_jax.core.samples import rows as rows_of
from pkd_jax.core.sampling import within
from pkd_jax.core.streams import stream_key, stream_seed
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.experiment.digests import array_digest, json_digest, splits_digest
from pkd_jax.experiment.pose_planning import candidate_pool, space_filling
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.real_source import prepare_arm
from pkd_jax.recordings.dfnn4gcc import ArmData, load_arm_dir
from pkd_jax.recordings.splits import training_split, validation_roles
from pkd_jax.studies.sim_arms import arm_inputs
from pkd_jax.teacher.mlse4pol import identify_on_valid


class Rows(NamedTuple):
    """The recorded rows of one cell, the same for every seed: (B, n) arrays and, for a pool,
    their row indices (B,)."""

    sys: Samples
    index: np.ndarray | None


def first(rows: Rows, b: int) -> Rows:
    """The first ``b`` rows (a smaller budget of a nested design)."""
    if b > int(rows.sys.q.shape[0]):
        raise ValueError(f"asked for the first {b} rows of a design of {rows.sys.q.shape[0]}")
    return Rows(Samples(*(x[:b] for x in rows.sys)), None if rows.index is None else rows.index[:b])


def distinct_rows(rows: Rows) -> int:
    """How many distinct (q, u) rows a cell records."""
    qu = np.concatenate([np.asarray(rows.sys.q, np.float64), np.asarray(rows.sys.u, np.float64)], axis=1)
    return int(len(np.unique(qu, axis=0)))


def usable(grid: Samples) -> np.ndarray:
    """The indices of the grid rows that count (mask > 0)."""
    return np.flatnonzero(np.asarray(grid.mask) > 0)


def uniform_q(rng: np.random.Generator, n: int, limits: JointLimits, chunk: int = 1024) -> np.ndarray:
    """(n, dof) poses uniform inside the box and the coupling limit, by rejection in chunks of a
    fixed size (so that the first rows do not depend on ``n``)."""
    out, have = [], 0
    while have < n:
        q = rng.uniform(limits.lower, limits.upper, (chunk, limits.lower.size))
        q = q[within(q, limits)]
        out.append(q)
        have += len(q)
    return np.concatenate(out)[:n]


class PoolSource(NamedTuple):
    """A real arm's grid recording as the pool of rows a policy reads."""

    name: str
    grid: Samples                     # the grid rows in recording order: the candidates
    valid: Samples                    # early-stopping rows (the even rows of the validation split)
    tests: dict                       # short name -> Samples
    theta: object                     # the json teacher (PTMParams)
    ptm_info: dict
    limits: JointLimits
    inputs: dict                      # digests of the data the cells depend on

    kind = "pool"
    fill_replicates = False           # k-centre over the pool is deterministic: one replicate

    def rows_at(self, idx) -> Rows:
        """The pool rows ``idx`` as a recording."""
        idx = np.asarray(idx, np.int64)
        return Rows(rows_of(self.grid, idx), idx)

    def random_design(self, rng: np.random.Generator, n: int, key) -> Rows:
        """``n`` usable rows in a random order (``key`` unused: reading a row adds no noise)."""
        return self.rows_at(rng.permutation(usable(self.grid))[:n])

    def fill_design(self, n: int, entropy, key) -> Rows:
        """Greedy k-centre over the usable rows in the encoded space (deterministic)."""
        ok = usable(self.grid)
        fill = space_filling(n, self.limits, np.asarray(self.grid.q, np.float64)[ok],
                             np.asarray(self.grid.u, np.float64)[ok])
        return self.rows_at(ok[fill.index])

    def candidates_left(self, rows: Rows) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """(poses, their recorded directions, row indices) of the usable rows not in ``rows``."""
        left = np.setdiff1d(usable(self.grid), np.asarray(rows.index, np.int64))
        return np.asarray(self.grid.q, np.float64)[left], np.asarray(self.grid.u, np.float64)[left], left

    def chosen(self, ids: np.ndarray, cand: np.ndarray, acq) -> dict:
        """A planning round's record: the chosen row indices."""
        return {"index": ids[acq.index].tolist()}

    def no_plan(self) -> dict:
        return {"index": []}

    def add_round(self, plan: dict, chosen: dict) -> dict:
        return {"index": plan["index"] + chosen["index"]}

    def planned_rows(self, start: Rows, plan: dict, round_key: Callable) -> Rows:
        """The start rows, then the planned ones, read (``round_key`` unused)."""
        return self.rows_at(np.concatenate([start.index, np.asarray(plan["index"], np.int64)]))


class SimSource(NamedTuple):
    """A simulated MTM: any pose inside the limits can be measured."""

    name: str
    grid: Samples                     # the grid rows in recording order
    valid: Samples
    tests: dict
    theta: object
    ptm_info: dict
    limits: JointLimits
    inputs: dict
    measure: Callable                 # (q, u, key) -> Samples, a measured recording of those poses
    candidates: np.ndarray            # (Nc, n) poses the planner chooses among

    kind = "sim"
    fill_replicates = True            # Sobol scramblings: one replicate per scrambling

    def random_design(self, rng: np.random.Generator, n: int, key) -> Rows:
        """``n`` poses uniform inside the limits with random directions, measured with ``key``."""
        q = uniform_q(rng, n, self.limits)
        u = rng.integers(0, 2, q.shape).astype(np.float64)
        return Rows(self.measure(q, u, key), None)

    def fill_design(self, n: int, entropy, key) -> Rows:
        """A scrambled Sobol design inside the limits (scrambling ``entropy``), measured with ``key``."""
        fill = space_filling(n, self.limits, seed=entropy)
        return Rows(self.measure(fill.q, fill.u, key), None)

    def candidates_left(self, rows: Rows) -> tuple[np.ndarray, None, np.ndarray]:
        """(poses, None: the planner chooses the directions, candidate rows) of the candidates
        not among the poses of ``rows``."""
        taken = {tuple(r) for r in np.asarray(rows.sys.q, np.float64).round(9).tolist()}
        left = np.asarray([i for i, c in enumerate(self.candidates.round(9).tolist()) if tuple(c) not in taken],
                          np.int64)
        return self.candidates[left], None, left

    def chosen(self, ids: np.ndarray, cand: np.ndarray, acq) -> dict:
        """A planning round's record: the chosen poses and directions."""
        return {"q": cand[acq.index].tolist(), "u": acq.u.tolist()}

    def no_plan(self) -> dict:
        return {"q_rounds": [], "u_rounds": []}

    def add_round(self, plan: dict, chosen: dict) -> dict:
        return {"q_rounds": plan["q_rounds"] + [chosen["q"]], "u_rounds": plan["u_rounds"] + [chosen["u"]]}

    def planned_rows(self, start: Rows, plan: dict, round_key: Callable) -> Rows:
        """The start rows, then every planned round measured with ``round_key(r)`` (so a resumed
        chain measures the same rows)."""
        rows = start.sys
        for r, (q, u) in enumerate(zip(plan["q_rounds"], plan["u_rounds"])):
            rows = concat(rows, self.measure(np.asarray(q, np.float32), np.asarray(u, np.float32), round_key(r)))
        return Rows(rows, None)


Source = PoolSource | SimSource


def real_source(arm: ArmData | str | Path, keep_outliers: bool = False) -> PoolSource:
    """A real arm's folder as a pool: its ``uniform/N4`` rows (implausible rows flagged by
    :func:`pkd_jax.recordings.quality.check_arm` are no candidates unless ``keep_outliers``),
    the even rows of its validation split for early stopping, its test splits untouched (and,
    where flagged, also without the flagged rows); :func:`pkd_jax.experiment.real_source.prepare_arm`."""
    if not isinstance(arm, ArmData):
        arm = load_arm_dir(arm)
    n = int(arm.splits[training_split(arm.splits)].q.shape[-1])
    if n != 6:
        raise ValueError(f"{arm.name}: the pose-efficiency study runs the MTM's teacher; the recordings have {n} joints")
    src = prepare_arm(arm, keep_outliers=keep_outliers)
    grid, valid, tests, theta, info = src.train, src.valid, src.tests, src.theta, src.ptm_info
    train_name, valid_name = src.train_name, src.valid_name
    inputs = {"data": splits_digest(arm.split_files)} if arm.split_files else {
        "data": array_digest(*(np.asarray(x) for s in arm.splits.values() for x in s))}
    progress(f"{arm.name}: pool {train_name} ({len(usable(grid))} rows), early stopping {len(usable(valid))} rows "
             f"of {valid_name}, tests {', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}; PTM {info['source']}")
    return PoolSource(arm.name, grid, valid, tests, theta, info, arm.limits, inputs)


def walk_pattern(n: int, per_joint: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(grid row index, u) of a grid walked out and back when no real arm's pattern is at hand:
    every configuration of :func:`pkd_jax.core.sampling.grid_configurations` in its order with
    every joint approached from below (u = 1), then in reverse order from above (u = 0)."""
    m = per_joint ** n
    idx = np.concatenate([np.arange(m), np.arange(m)[::-1]])
    u = np.concatenate([np.ones((m, n)), np.zeros((m, n))])
    return idx, u


CANDIDATES_STREAM = "planner candidates"


def twin_source(pattern_arm: ArmData | str | Path | None = None, seed: int = 0, n_candidates: int = 8192,
                name: str = "twin") -> SimSource:
    """The twin MTM (or ``name``, another simulated MTM of the registry): its grid replayed in the
    order and directions of ``pattern_arm``'s ``uniform/N4`` (:func:`grid_pattern`; None:
    :func:`walk_pattern`), 160 validation and 400 test poses measured like a real arm's (the
    stream :data:`pkd_jax.arms.recorded_grid.GRID_STREAM` of ``seed``: the twin study's data),
    the noiseless test set beside them; planned rows among ``n_candidates`` poses inside the
    limits (the stream :data:`CANDIDATES_STREAM`)."""
    named = load_named(name)
    arm = named.arm
    if pattern_arm is None:
        idx, u = walk_pattern(arm.n)
        pattern = "walk_pattern (out with u = 1, back with u = 0)"
    else:
        pa = pattern_arm if isinstance(pattern_arm, ArmData) else load_arm_dir(pattern_arm)
        idx, u = grid_pattern(pa)
        pattern = pa.name
    sets = sim_sets(arm, named.noise, stream_key(seed, GRID_STREAM), idx, u)
    valid, _ = validation_roles(sets.valid)
    theta, info = identify_on_valid(sets.train, valid)
    info["source"] = "least squares on the full simulated grid, order and ridge chosen on the even validation rows"
    cand = candidate_pool(arm.limits, n_candidates, seed=stream_seed(seed, CANDIDATES_STREAM))

    def measure(q, uu, key):
        return measure_poses(arm, named.noise, key, q, uu)

    inputs = {**arm_inputs(arm), "noise": json_digest([np.asarray(x).tolist() for x in named.noise]),
              "pattern": array_digest(np.asarray(idx), np.asarray(u))}
    progress(f"{name}: grid of {len(idx)} rows in the pattern of {pattern}; {n_candidates} planner candidates")
    return SimSource(name, sets.train, valid, {"test": sets.test, "test_noiseless": sets.test_clean}, theta,
                     {**info, "pattern": pattern}, arm.limits, inputs, measure, cand)


__all__ = ["CANDIDATES_STREAM", "PoolSource", "Rows", "SimSource", "Source", "distinct_rows", "first",
           "real_source", "twin_source", "uniform_q", "usable", "walk_pattern"]
