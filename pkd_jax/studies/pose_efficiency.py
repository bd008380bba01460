"""How many poses to record, and which: test RRMSE against the number of recorded rows for four
recording policies and two teachers (docs/pose-efficiency.md).

A budget B is the number of distinct rows recorded: every member (seed) of a cell trains on the
same B rows, and a cell records ``distinct_rows`` (= B, checked). The policies:

- ``grid``: the dVRK / paper grid in its recording order, the first B rows of ``uniform/N4``;
- ``random``: B rows at random, replicate r drawn with ``numpy.random.default_rng([seed, r])``,
  nested over budgets (a larger budget adds rows to a smaller one's);
- ``spacefill``: :func:`pkd_jax.experiment.pose_planning.space_filling`, nested: on a pool greedy
  k-centre over the candidates in the encoded (sin q, cos q) space (deterministic, one
  replicate), on a simulated arm a scrambled Sobol sequence inside the limits (replicate r:
  scrambling seed [seed, r]);
- ``planned``: the space-filling design's first budget (the ``spacefill`` replicate's rows),
  then rounds of at most :data:`pkd_jax.experiment.acquisition.MAX_BATCH` rows up to each
  larger budget: members trained on bootstrap resamples of the rows recorded so far
  (:func:`bootstrap_members`) choose among the candidates not yet recorded by the integrated
  variance reduction over a uniform reference sample inside the limits, a quarter of each
  batch space-filling (:func:`plan_round`, :func:`pkd_jax.experiment.acquisition.plan_batch`,
  the planner ``sweeps/plan_poses.py`` ships). Its settings were fixed before it ran, not tuned.

``grid`` is deterministic and has one replicate; ``random`` (and on a simulated arm
``spacefill`` and ``planned``) has :attr:`PoseConfig.replicates`, each replicate a cell of its
own; on a pool, k-centre and the planner from it are deterministic (one replicate).

The teacher of a cell (:func:`cell_teacher`):

- ``json``: the arm's dVRK json (the dVRK tool's own recording), else (the twin) the
  least-squares PTM of the full grid, order and ridge chosen on the early-stopping rows;
- ``rows``: the least-squares PTM of the cell's B rows only, order and ridge chosen on the
  early-stopping rows (:func:`pkd_jax.teacher.mlse4pol.identify_on_valid`): the teacher a user
  who records B rows has.

Two sources of rows (:class:`Source`):

- a real arm, pool-based (:func:`real_source`): the candidates are the rows of its ``uniform/N4``
  recording (each grid configuration with the direction it was recorded in); to record a row is
  to read it. The validation and test splits are other recordings and never candidates;
- the twin MTM (:func:`twin_source`): the grid is a real arm's grid pattern replayed on the
  twin; random, space-filling and planned rows lie anywhere inside the limits (planned: among
  ``n_candidates`` poses drawn inside the limits, each joint approached from the direction the
  planner chooses), measured by simulation with the twin's noise.

One cell is one policy, teacher, replicate and budget (key ``<policy>_<teacher>_r<r>_<B>``; the
full grid ``full_<teacher>``): the paper's PKD (the real-arm protocol
:data:`pkd_jax.experiment.protocols.REAL`, its reference schedule), every seed in one vmapped
training call on the same rows, early stopping on the even rows of the validation split, the
teacher samples of seed s drawn with the seed's key from the cell's teacher. A cell is keyed by
its configuration, teacher and rows digest; every budget's cell has the same shape (rows padded
with mask 0), so one compiled program serves them all. The members' and the teacher's
predictions on the test splits are kept beside the cell for the bootstrap intervals, which
resample the replicates, the test poses and the seeds
(:func:`pkd_jax.experiment.intervals.bootstrap_replicates`). Rows per curve: ``PKD`` (the mean
over replicates and seeds of one model's RRMSE), ``ensemble`` (the mean over replicates of the
seed ensemble's), and under the ``rows`` teacher ``PTM`` (that teacher alone).

    from pkd_jax.studies import pose_efficiency as pe
    summary = pe.run(pe.PoseConfig(arms=("twin", "MTML_34863")), "results/pose_efficiency")   # every arm
    src = pe.real_source("../shared/data/dfnn4gcc/MTML_34863")                                 # one source
    results = pe.run_source(src, pe.PoseConfig(), "results/pose_efficiency/MTML_34863")
"""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from pkd_jax.arms.recorded_grid import grid_pattern, sim_sets
from pkd_jax.arms.registry import load_named
from pkd_jax.arms.sim import measure_poses
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.samples import concat, pad, repeat
from pkd_jax.core.samples import rows as rows_of
from pkd_jax.core.sampling import within
from pkd_jax.core.train import config_record
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.experiment.acquisition import (
    DIRECTION_DISTANCE,
    FILL_SHARE,
    LOCALISATION,
    MAX_BATCH,
    REFERENCE_POSES,
    bootstrap_masks,
    next_rows,
)
from pkd_jax.experiment.config import Opt, check_group, check_positive, require
from pkd_jax.experiment.digests import array_digest, json_digest, splits_digest
from pkd_jax.experiment.intervals import (
    DEFAULT_DRAWS,
    bootstrap_replicates,
    bootstrap_replicates_difference,
    bootstrap_row,
    row_errors,
)
from pkd_jax.experiment.learners import cell_spec, learner, train_grid
from pkd_jax.experiment.pose_planning import candidate_pool, member_predictions, plot_plan, space_filling, write_plan
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.results import parse_arm_files, read_real_results
from pkd_jax.experiment.runner import describe_timing
from pkd_jax.experiment.store import (
    CellStore,
    atomic_write_csv,
    atomic_write_json,
    cell_commits,
    commit_comment,
    members_path,
    progress,
    provenance,
    read_members,
    run_cells,
    write_members,
    write_table,
)
from pkd_jax.recordings.dfnn4gcc import DEFAULT_DATA_DIR, REVOLUTE, ArmData, load_arm_dir
from pkd_jax.recordings.dvrk_session import SECONDS_PER_POSE
from pkd_jax.recordings.quality import check_arm, exclude
from pkd_jax.recordings.splits import pick_splits, training_split, validation_roles
from pkd_jax.studies.sim_arms import arm_inputs
from pkd_jax.teacher.mlse4pol import from_dvrk_json, identify_on_valid, ptm_predict, sample_ptm

POLICIES = ("grid", "random", "spacefill", "planned")
TEACHERS = ("json", "rows")
"""``json``: the arm's dVRK json (the twin: the full grid's least squares); ``rows``: the least
squares of the cell's own rows (:func:`cell_teacher`)."""
BUDGETS = (32, 64, 128, 256, 512, 2048)
"""Distinct recorded rows per cell (the full grid, 8192 rows on the MTMs, is one more cell per
teacher, ``full_<teacher>``)."""
SECONDS_PER_ROW = SECONDS_PER_POSE
"""Recording time per row (s) for the hours axis: the dVRK tool's own sessions, 0.96 s a pose
(:data:`pkd_jax.recordings.dvrk_session.SECONDS_PER_POSE`; the paper's protocol took about 1.6 s
a row, four hours for the 8192 grid rows and some 600 random poses)."""
PAIRS = (("planned", "random"), ("planned", "grid"), ("random", "grid"), ("spacefill", "random"),
         ("spacefill", "grid"), ("planned", "spacefill"))
"""The paired differences between policies reported at every budget."""
CELL_FORMAT = 2


DATA_DIR = DEFAULT_DATA_DIR
"""The folder of ``<ARM>_<SN>`` arm folders the study looks in, relative to the working directory."""


def real_references(items) -> dict:
    """{arm: file} of ``--real-results`` ARM=FILE strings (a real-arm study's results.json per arm;
    :func:`pkd_jax.experiment.results.parse_arm_files`); ValueError naming a malformed one or a
    missing file."""
    return {a: str(p) for a, p in parse_arm_files(items, must_exist=True).items()}


class PoseConfig(NamedTuple):
    """One pose-efficiency study: the training and interval settings (a cell's configuration,
    :func:`prepare`) and the sources it runs on (``data_dir``, ``arms``, ``real_results``,
    ``candidates``, ``seconds_per_row``: never in a cell's key); the options of
    ``sweeps/pose_efficiency.py`` (:mod:`pkd_jax.experiment.config`)."""

    seeds: int = 10
    budgets: tuple = BUDGETS
    policies: tuple = POLICIES
    teachers: tuple = TEACHERS
    replicates: int = 5             # independent draws of the random (and the simulated space-filling) rows
    T_p: int = 30000
    max_epochs: int = 2000
    group: object = "auto"          # members in lock-step groups (train_many); None: one vmapped call
    draws: int = DEFAULT_DRAWS      # bootstrap draws
    seed: int = 0                   # random rows, the twin's data and candidates
    data_dir: str = DATA_DIR        # the folder of <ARM>_<SN> arm folders
    arms: tuple | None = None       # "twin" and / or arm folders under data_dir (None: twin + every arm with a gc json)
    real_results: tuple = ()        # ARM=FILE: a real-arm study's results.json, its full-grid selected row a line
    candidates: int = 8192          # the twin's planner candidates inside the limits
    seconds_per_row: float = SECONDS_PER_ROW   # recording time per row, the figures' hours axis

    OPTIONS = {
        "data_dir": Opt("folder of <ARM>_<SN> arm folders"),
        "arms": Opt("twin and / or arm folder names under --data-dir (default: twin and every arm with a gc json)",
                    type=str, many=True),
        "real_results": Opt("a real-arm study's results.json per arm: its full-grid selected row becomes a line",
                            metavar="ARM=FILE"),
        "seeds": Opt("seeds per cell, all trained on the same rows"),
        "budgets": Opt("distinct recorded rows per cell", type=int),
        "policies": Opt("the recording policies", choices=POLICIES),
        "teachers": Opt("json: the arm's dVRK json (the twin: its full grid's least squares); rows: least squares of "
                        "each cell's recorded rows only", choices=TEACHERS),
        "replicates": Opt("independent draws of the random rows (and of the twin's space-filling rows)"),
        "T_p": Opt("T^p", flags=("--teacher-samples",)),
        "max_epochs": Opt("epochs at most"),
        "draws": Opt("bootstrap draws"),
        "candidates": Opt("the twin's planner candidates inside the limits"),
        "seconds_per_row": Opt("recording time per row for the hours axis"),
        "seed": Opt("master seed: the random rows, the twin's data and candidates"),
        "group": Opt("members in lock-step groups: 'auto', 'all' (one vmapped call) or a number", quick=False),
    }

    @classmethod
    def quick(cls, **kw) -> "PoseConfig":
        """The smoke-run preset: 2 seeds, 2 replicates, budgets 32 and 64, 2000 teacher samples,
        150 epochs, 200 bootstrap draws."""
        return cls(**{**dict(seeds=2, budgets=(32, 64), replicates=2, T_p=2000, max_epochs=150, draws=200), **kw})

    def validate(self) -> "PoseConfig":
        """The checked config (sequences as tuples, ``group`` parsed, the ``real_results`` strings
        well formed and their files there); ValueError naming the option."""
        c = self._replace(budgets=tuple(self.budgets), policies=tuple(self.policies), teachers=tuple(self.teachers),
                          arms=None if self.arms is None else tuple(self.arms), real_results=tuple(self.real_results),
                          data_dir=str(self.data_dir))
        check_positive(c, "seeds", "replicates", "T_p", "max_epochs", "candidates")
        require(len(c.budgets) > 0, "--budgets: give one budget at least")
        require(min(c.budgets) >= 1, f"--budgets must be >= 1, got {min(c.budgets)}")
        for field, known in (("policies", POLICIES), ("teachers", TEACHERS)):
            got = getattr(c, field)
            require(len(got) > 0, f"--{field}: give one at least of {list(known)}")
            bad = [x for x in got if x not in known]
            require(not bad, f"--{field}: unknown {bad}; known: {list(known)}")
        c = c._replace(group=check_group(c.group))
        check_positive(c, "draws", least=100)
        require(c.seconds_per_row > 0, f"--seconds-per-row must be > 0, got {c.seconds_per_row}")
        require(c.arms is None or len(c.arms) > 0, "--arms: give one arm at least (or leave it out: all)")
        real_references(c.real_results)
        return c


class Source(NamedTuple):
    """Where a study's rows come from and what they are scored on."""

    name: str
    kind: str                         # "pool" (a real arm's grid recording) or "sim" (a simulated arm)
    grid: Samples                     # the grid rows in recording order (pool: the candidates)
    valid: Samples                    # early-stopping rows (the even rows of the validation split)
    tests: dict                       # short name -> Samples
    theta: object                     # the teacher (PTMParams)
    ptm_info: dict
    limits: JointLimits
    inputs: dict                      # digests of the data the cells depend on
    measure: Callable | None = None   # sim: (q, u, key) -> Samples, a measured recording of those poses
    candidates: np.ndarray | None = None   # sim: (Nc, n) poses the planner chooses among


# ------------------------------------------------------------------------------------ sources
def _ok_rows(s: Samples) -> np.ndarray:
    return np.flatnonzero(np.asarray(s.mask) > 0)


def real_source(arm: ArmData | str | Path, keep_outliers: bool = False) -> Source:
    """A real arm's folder as a pool: its ``uniform/N4`` rows (implausible rows flagged by
    :func:`pkd_jax.recordings.quality.check_arm` are no candidates unless ``keep_outliers``),
    the even rows of its validation split for early stopping, its test splits untouched."""
    if not isinstance(arm, ArmData):
        arm = load_arm_dir(arm)
    train_name = training_split(arm.splits)
    valid_name, test_names = pick_splits(arm.splits)
    quality = check_arm(arm)
    progress(quality.summary_line())
    grid, valid_all = arm.splits[train_name], arm.splits[valid_name]
    if not keep_outliers:
        grid, valid_all = exclude(grid, quality.flags, train_name), exclude(valid_all, quality.flags, valid_name)
    valid, _ = validation_roles(valid_all)
    tests = {k.split("/")[-1]: arm.splits[k] for k in test_names}
    n = int(grid.q.shape[-1])
    if n != 6:
        raise ValueError(f"{arm.name}: the pose-efficiency study runs the MTM's teacher; the recordings have {n} joints")
    if arm.gc_json is not None:
        theta, info = from_dvrk_json(arm.gc_json), {"source": arm.gc_json.name}
    else:
        theta, info = identify_on_valid(grid, valid)
        info["source"] = (f"least squares on the full {train_name}, order and ridge chosen on the even rows of "
                          f"{valid_name} (no dVRK json)")
    inputs = {"data": splits_digest(arm.split_files)} if arm.split_files else {
        "data": array_digest(*(np.asarray(x) for s in arm.splits.values() for x in s))}
    progress(f"{arm.name}: pool {train_name} ({len(_ok_rows(grid))} rows), early stopping {len(_ok_rows(valid))} rows "
             f"of {valid_name}, tests {', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}; PTM {info['source']}")
    return Source(arm.name, "pool", grid, valid, tests, theta, info, arm.limits, inputs)


def walk_pattern(n: int, per_joint: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(grid row index, u) of a grid walked out and back when no real arm's pattern is at hand:
    every configuration of :func:`pkd_jax.core.sampling.grid_configurations` in its order with
    every joint approached from below (u = 1), then in reverse order from above (u = 0)."""
    m = per_joint ** n
    idx = np.concatenate([np.arange(m), np.arange(m)[::-1]])
    u = np.concatenate([np.ones((m, n)), np.zeros((m, n))])
    return idx, u


def twin_source(pattern_arm: ArmData | str | Path | None = None, seed: int = 0, n_candidates: int = 8192,
                name: str = "twin") -> Source:
    """The twin MTM (or ``name``, another simulated MTM of the registry): its grid replayed in the
    order and directions of ``pattern_arm``'s ``uniform/N4`` (:func:`grid_pattern`; None:
    :func:`walk_pattern`), 160 validation and 400 test poses measured like a real arm's, the
    noiseless test set beside them; planned rows among ``n_candidates`` poses inside the limits."""
    named = load_named(name)
    arm = named.arm
    if pattern_arm is None:
        idx, u = walk_pattern(arm.n)
        pattern = "walk_pattern (out with u = 1, back with u = 0)"
    else:
        pa = pattern_arm if isinstance(pattern_arm, ArmData) else load_arm_dir(pattern_arm)
        idx, u = grid_pattern(pa)
        pattern = pa.name
    sets = sim_sets(arm, named.noise, jax.random.PRNGKey(seed + 1), idx, u)
    valid, _ = validation_roles(sets.valid)
    theta, info = identify_on_valid(sets.train, valid)
    info["source"] = "least squares on the full simulated grid, order and ridge chosen on the even validation rows"
    cand = candidate_pool(arm.limits, n_candidates, seed=seed + 2)

    def measure(q, uu, key):
        return measure_poses(arm, named.noise, key, q, uu)

    inputs = {**arm_inputs(arm), "noise": json_digest([np.asarray(x).tolist() for x in named.noise]),
              "pattern": array_digest(np.asarray(idx), np.asarray(u))}
    progress(f"{name}: grid of {len(idx)} rows in the pattern of {pattern}; {n_candidates} planner candidates")
    return Source(name, "sim", sets.train, valid, {"test": sets.test, "test_noiseless": sets.test_clean}, theta,
                  {**info, "pattern": pattern}, arm.limits, inputs, measure, cand)


# ------------------------------------------------------------------------------------ rows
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


def grid_rows(src: Source, b: int) -> Rows:
    """The first ``b`` usable rows of the grid in recording order."""
    idx = _ok_rows(src.grid)[:b]
    return Rows(rows_of(src.grid, idx), idx)


def _uniform_q(rng: np.random.Generator, n: int, limits: JointLimits, chunk: int = 1024) -> np.ndarray:
    """(n, dof) poses uniform inside the box and the coupling limit, by rejection in chunks of a
    fixed size (so that the first rows do not depend on ``n``)."""
    out, have = [], 0
    while have < n:
        q = rng.uniform(limits.lower, limits.upper, (chunk, limits.lower.size))
        q = q[within(q, limits)]
        out.append(q)
        have += len(q)
    return np.concatenate(out)[:n]


def random_rows(src: Source, b: int, replicate: int, seed: int = 0, b_max: int | None = None) -> Rows:
    """Replicate ``replicate``'s first ``b`` of ``b_max`` random rows (nested over budgets),
    drawn with ``numpy.random.default_rng([seed, replicate])``: a pool's rows in a random order;
    a simulated arm's poses uniform inside the limits with random directions, measured once at
    ``b_max`` (noise key ``fold_in(PRNGKey(seed + 3), replicate)``)."""
    b_max = b if b_max is None else b_max
    rng = np.random.default_rng([seed, replicate])
    if src.kind == "pool":
        return first(grid_index_rows(src, rng.permutation(_ok_rows(src.grid))[:b_max]), b)
    q = _uniform_q(rng, b_max, src.limits)
    u = rng.integers(0, 2, q.shape).astype(np.float64)
    key = jax.random.fold_in(jax.random.PRNGKey(seed + 3), replicate)
    return first(Rows(src.measure(q, u, key), None), b)


def spacefill_rows(src: Source, b: int, replicate: int, seed: int = 0, b_max: int | None = None) -> Rows:
    """The first ``b`` of ``b_max`` space-filling rows
    (:func:`pkd_jax.experiment.pose_planning.space_filling`, nested over budgets): a pool's
    greedy k-centre over its usable rows (deterministic: ``replicate`` is not used); a simulated
    arm's scrambled Sobol poses (scrambling seed ``[seed, replicate]``) measured once at
    ``b_max`` (noise key ``fold_in(PRNGKey(seed + 5), replicate)``)."""
    b_max = b if b_max is None else b_max
    if src.kind == "pool":
        ok = _ok_rows(src.grid)
        fill = space_filling(b_max, src.limits, np.asarray(src.grid.q, np.float64)[ok],
                             np.asarray(src.grid.u, np.float64)[ok])
        return first(grid_index_rows(src, ok[fill.index]), b)
    fill = space_filling(b_max, src.limits, seed=[seed, replicate])
    key = jax.random.fold_in(jax.random.PRNGKey(seed + 5), replicate)
    return first(Rows(src.measure(fill.q, fill.u, key), None), b)


def grid_index_rows(src: Source, idx) -> Rows:
    """The pool rows ``idx`` as a recording."""
    idx = np.asarray(idx, np.int64)
    return Rows(rows_of(src.grid, idx), idx)


_ROWS_TEACHERS: dict = {}


def cell_teacher(src: Source, rows: Rows, teacher: str) -> tuple:
    """(PTMParams, info) of a cell's teacher: ``json``, the source's own (the arm's dVRK json;
    the twin's full-grid least squares); ``rows``, the least squares of the cell's rows only,
    order and ridge chosen on the early-stopping rows (never a test row)."""
    if teacher == "json":
        return src.theta, dict(src.ptm_info)
    if teacher == "rows":
        key = (_rows_digest(rows), array_digest(*(np.asarray(x) for x in src.valid)))
        if key not in _ROWS_TEACHERS:          # the fit is a function of these arrays alone
            if len(_ROWS_TEACHERS) >= 512:
                _ROWS_TEACHERS.clear()
            theta, info = identify_on_valid(rows.sys, src.valid)
            info["source"] = (f"least squares on the cell's {int(rows.sys.q.shape[0])} rows, order and ridge "
                              f"chosen on the early-stopping rows")
            _ROWS_TEACHERS[key] = (theta, info)
        theta, info = _ROWS_TEACHERS[key]
        return theta, dict(info)
    raise ValueError(f"unknown teacher {teacher!r}; known: {list(TEACHERS)}")


def _theta_digest(theta) -> str:
    return array_digest(*(np.asarray(x) for x in theta))


def _candidates_left(src: Source, recorded: dict) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(candidate poses (Nc, n), their fixed directions or None, their ids) not yet recorded: a
    pool's usable rows (ids: row indices), a simulated arm's candidates (ids: candidate rows)."""
    if src.kind == "pool":
        left = np.setdiff1d(_ok_rows(src.grid), np.asarray(recorded["index"], np.int64))
        return (np.asarray(src.grid.q, np.float64)[left], np.asarray(src.grid.u, np.float64)[left], left)
    taken = {tuple(r) for r in np.asarray(recorded["q"], np.float64).round(9).tolist()}
    left = np.asarray([i for i, c in enumerate(src.candidates.round(9).tolist()) if tuple(c) not in taken], np.int64)
    return src.candidates[left], None, left


def bootstrap_members(pp: Prepared, rows: Rows, theta, seed, pad_to: int = 0) -> tuple:
    """The planner's ensemble: every seed on its own bootstrap resample of ``rows``
    (:func:`pkd_jax.experiment.acquisition.bootstrap_masks` with ``seed``; padded to ``pad_to``
    rows as the cells are, so that one program serves both) with teacher samples of ``theta``,
    in one vmapped call; (TrainResult, timing)."""
    src, pc = pp.src, pp.pc
    cfg, hp, grid = pp.spec
    sys_ = pad(rows.sys, max(pad_to, int(rows.sys.q.shape[0])))
    masks = bootstrap_masks(np.asarray(sys_.mask), pc.seeds, seed)
    sys_ = repeat(sys_, pc.seeds)._replace(mask=jnp.asarray(masks, sys_.mask.dtype))
    _, _, _, res, t = train_grid(cfg, hp, grid, pp.init_keys, sys_, repeat(src.valid, pc.seeds), {}, REVOLUTE,
                                 teacher_samples(pp, theta), group=pc.group)
    return res, t


def plan_round(pp: Prepared, rows: Rows, recorded: dict, theta, k: int, seed, pad_to: int = 0) -> dict:
    """The next ``k`` planned rows after ``rows``: bootstrap members (:func:`bootstrap_members`)
    score the candidates not yet recorded by integrated variance reduction over a uniform
    reference sample inside the limits, a quarter of the batch space-filling
    (:func:`pkd_jax.experiment.acquisition.plan_batch`, the planner of ``sweeps/plan_poses.py``);
    the noise s_j^2 is the members' residual on the early-stopping rows, the joint weight 1 / RMS
    of the teacher's torque over the reference. Returns {"index"} (pool) or {"q", "u"} (sim), with
    the batch's kinds, gains and timing."""
    src = pp.src
    res, t = bootstrap_members(pp, rows, theta, seed, pad_to)
    predict = lambda q, u: member_predictions(res.params, res.stats, REVOLUTE, q, u)
    cand, cand_u, ids = _candidates_left(src, recorded)
    t0 = time.perf_counter()
    acq = next_rows(predict, cand, k, src.limits, teacher=theta, valid=src.valid, cand_u=cand_u,
                    recorded=np.asarray(rows.sys.q, np.float64), recorded_u=np.asarray(rows.sys.u, np.float64),
                    seed=int(np.sum(np.asarray(seed))) + 11)
    info = {"kinds": {kind: int((acq.kind == kind).sum()) for kind in ("ivr", "fill")},
            "integrated_variance": [float(acq.integrated_variance[0]), float(acq.integrated_variance[-1])],
            "noise": acq.noise.tolist(), "weight": acq.weight.tolist(), "candidates": int(len(cand)),
            "select_s": round(time.perf_counter() - t0, 2), "timing": t,
            "stop_epoch": np.asarray(res.stop_epoch).tolist()}
    if src.kind == "pool":
        return {"index": ids[acq.index].tolist(), **info}
    return {"q": cand[acq.index].tolist(), "u": acq.u.tolist(), **info}


def planned_rows(src: Source, chosen: dict, seed: int = 0, replicate: int = 0, b_max: int | None = None) -> Rows:
    """The planned rows so far as a recording: the space-filling start (the ``spacefill``
    policy's replicate's first rows, :func:`spacefill_rows`), then the planned rounds, pool rows
    read, simulated rows measured (round r with key ``fold_in(PRNGKey(seed + 4), [replicate, r])``,
    so a resumed chain measures the same rows)."""
    start = spacefill_rows(src, int(chosen["start"]), replicate, seed, b_max)
    if src.kind == "pool":
        return grid_index_rows(src, np.concatenate([start.index, np.asarray(chosen["index"], np.int64)]))
    rows = start.sys
    for r, (q, u) in enumerate(zip(chosen["q_rounds"], chosen["u_rounds"])):
        key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(seed + 4), replicate), r)
        rows = concat(rows, src.measure(np.asarray(q, np.float32), np.asarray(u, np.float32), key))
    return Rows(rows, None)


# ------------------------------------------------------------------------------------ cells
class Prepared(NamedTuple):
    src: Source
    pc: PoseConfig
    spec: tuple
    init_keys: jax.Array
    ptm_keys: jax.Array
    base: dict


def prepare(src: Source, pc: PoseConfig) -> Prepared:
    """The learner's spec and every seed's initialisation and teacher-sample keys (as the
    real-arm study draws them: seed s -> PRNGKey(s) split into the two)."""
    for t in pc.teachers:
        if t not in TEACHERS:
            raise ValueError(f"unknown teacher {t!r}; known: {list(TEACHERS)}")
    if pc.replicates < 1:
        raise ValueError(f"PoseConfig.replicates must be >= 1, got {pc.replicates}")
    cfg, hp, grid = spec = cell_spec(learner("PKD"), REAL, revolute=REVOLUTE, max_epochs=pc.max_epochs, beyond=False,
                                     T_p=pc.T_p)
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(pc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    base = {"arm": src.name, "kind": src.kind, "seeds": pc.seeds, "T_p": pc.T_p, "max_epochs": pc.max_epochs,
            "learner": "PKD", "cfg": config_record(cfg), "hyper": hp, "grid": grid, "cell_format": CELL_FORMAT}
    return Prepared(src, pc, spec, init_keys, ptm_keys, base)


def teacher_samples(pp: Prepared, theta) -> Samples:
    """(seeds, T_p, n) every seed's teacher samples of ``theta`` (seed s: its own key)."""
    return jax.vmap(lambda k: sample_ptm(k, theta, pp.pc.T_p, pp.src.limits))(pp.ptm_keys)


def _rows_digest(rows: Rows) -> str:
    return array_digest(*(np.asarray(x) for x in rows.sys))


def train_cell(pp: Prepared, rows: Rows, theta, out: Path, key: str, pad_to: int = 0):
    """Every seed on the same rows (padded to ``pad_to`` rows with mask 0,
    :func:`pkd_jax.core.samples.pad`) with teacher samples of ``theta``, in one vmapped call;
    (cell dict, TrainResult). The members' and the teacher's predictions on every test split go
    to :func:`members_path` (their digest into the cell)."""
    src, pc = pp.src, pp.pc
    cfg, hp, grid = pp.spec
    # every budget padded to one row count (mask 0): one compiled program serves all cells
    sys_ = repeat(pad(rows.sys, max(pad_to, int(rows.sys.q.shape[0]))), pc.seeds)
    err, _, pred, res, t = train_grid(cfg, hp, grid, pp.init_keys, sys_,
                                      repeat(src.valid, pc.seeds), src.tests, REVOLUTE, teacher_samples(pp, theta),
                                      group=pc.group)
    preds = {k: np.asarray(pred[k][:, 0], np.float32) for k in src.tests}
    ptm = {k: np.asarray(ptm_predict(theta, s.q, s.u), np.float32) for k, s in src.tests.items()}
    arrays = {**{f"pred_{k}": v for k, v in preds.items()}, **{f"teacher_{k}": v for k, v in ptm.items()}}
    digest = write_members(members_path(out, key), arrays)
    tests = src.tests
    cell = {"rows": int(rows.sys.q.shape[0]), "rows_digest": _rows_digest(rows),
            "members_digest": digest,
            "rrmse": {k: {"per_seed": (100 * err[k][:, 0]).round(4).tolist(),
                          "ensemble": (100 * np.asarray(rrmse(jnp.asarray(p.mean(0)), tests[k].tau,
                                                              tests[k].mask))).round(4).tolist(),
                          "teacher": (100 * np.asarray(rrmse(jnp.asarray(ptm[k]), tests[k].tau,
                                                             tests[k].mask))).round(4).tolist()}
                      for k, p in preds.items()},
            "timing": t, "stop_epoch": np.asarray(res.stop_epoch).tolist()}
    if rows.index is not None:
        cell["index"] = np.asarray(rows.index).tolist()
    progress(f"{key}: {describe_timing(t)}; " + ", ".join(
        f"{k} PKD {np.mean(np.asarray(v['per_seed']).mean(-1)):.1f} %, ensemble {np.mean(v['ensemble']):.1f} %, "
        f"teacher {np.mean(v['teacher']):.1f} %" for k, v in cell["rrmse"].items()))
    return cell, res


def member_predictions_of(out: Path, key: str) -> dict:
    """{split: (seeds, N, n)} the members' test predictions of a cell (:func:`members_path`)."""
    return read_members(members_path(out, key), "pred_")


def teacher_predictions_of(out: Path, key: str) -> dict:
    """{split: (N, n)} the test predictions of a cell's teacher (:func:`members_path`)."""
    return read_members(members_path(out, key), "teacher_")


def _members_ok(out: Path, key: str, cell: dict) -> bool:
    return read_members(members_path(out, key), digest=cell.get("members_digest")) is not None


class _Runner:
    """The resumable cell loop of one study: a cell is reused only with the same configuration,
    inputs, teacher and rows, and with its members file intact (else recomputed, never
    trusted)."""

    def __init__(self, pp: Prepared, out: Path, recompute: bool, pad_to: int = 0):
        self.pp, self.out, self.recompute, self.pad_to = pp, Path(out), recompute, pad_to
        self.store = CellStore(out, pp.src.inputs)
        self.prov = provenance()       # the code this process loaded, for every cell it computes
        self.done: dict = {}
        self.order: list = []

    def cell(self, key: str, policy: str, teacher: str, replicate: int, budget: int, rows: Rows,
             after: Callable | None = None) -> dict:
        """The cell ``key`` trained on ``rows`` under ``teacher``; ``after(res, theta)`` adds
        to a freshly computed cell (the next planned round)."""
        n = distinct_rows(rows)
        if n != int(budget):
            raise ValueError(f"{key}: the rows hold {n} distinct rows, not the budget {budget}")
        theta, info = cell_teacher(self.pp.src, rows, teacher)
        meta = {"policy": policy, "teacher": teacher, "replicate": int(replicate), "budget": int(budget)}
        conf = {**self.pp.base, **meta, "rows": _rows_digest(rows), "teacher_params": _theta_digest(theta),
                "teacher_info": info}
        old, _ = self.store.lookup(key, conf)
        if old is not None and not _members_ok(self.out, key, old):
            progress(f"{key}: its members file is missing or does not match the cell; recomputing")
            self.store.path(key).unlink(missing_ok=True)

        def compute(_k):
            cell, res = train_cell(self.pp, rows, theta, self.out, key, self.pad_to if policy != "full" else 0)
            cell.update({**meta, "distinct_rows": n, "teacher_info": info})
            if after is not None:
                cell.update(after(res, theta))
            return cell

        got = run_cells(self.store, [(key, conf)], compute,
                        lambda _k: (f"{self.pp.pc.seeds} seeds on the same {n} {policy} rows, teacher {teacher}, "
                                    f"in one jitted call"),
                        recompute=self.recompute, prov=self.prov)
        self.done.update(got)
        self.order.append(key)
        return got[key]

    def plan(self, key: str, teacher: str, replicate: int, size: int, rows: Rows, recorded: dict, k: int) -> dict:
        """The planning round ``key`` (:func:`plan_round`): its next ``k`` rows, stored like a cell
        (keyed by the configuration, the teacher, the rows and the acquisition's settings)."""
        theta, info = cell_teacher(self.pp.src, rows, teacher)
        seed = [int(self.pp.pc.seed), 7, int(replicate), int(size), TEACHERS.index(teacher)]
        conf = {**self.pp.base, "policy": "plan", "teacher": teacher, "replicate": int(replicate), "size": int(size),
                "k": int(k), "rows": _rows_digest(rows), "teacher_params": _theta_digest(theta),
                "bootstrap_seed": seed, "acquisition": {"reference": REFERENCE_POSES, "localisation": LOCALISATION,
                                                        "direction_distance": DIRECTION_DISTANCE,
                                                        "fill_share": FILL_SHARE}}
        got = run_cells(self.store, [(key, conf)],
                        lambda _k: {**plan_round(self.pp, rows, recorded, theta, k, seed, self.pad_to),
                                    "teacher_info": info},
                        lambda _k: (f"{self.pp.pc.seeds} bootstrap members on the {size} planned rows, teacher "
                                    f"{teacher}; the next {k} rows"),
                        recompute=self.recompute, prov=self.prov)
        return got[key]

    def alias(self, key: str, same_as: str, teacher: str, info: dict, **meta) -> dict:
        """``key`` is the cell ``same_as`` (the same rows and the same teacher parameters);
        ``meta`` overrides its policy or replicate."""
        self.done[key] = {**self.done[same_as], "teacher": teacher, "teacher_info": info, "same_as": same_as, **meta}
        progress(f"{key}: the same rows and teacher parameters as {same_as}; its cell is reused")
        return self.done[key]


def replicates_of(src: Source, pc: PoseConfig, policy: str) -> int:
    """How many replicates a policy has: ``random`` pc.replicates; ``spacefill`` and ``planned``
    (which starts from it) pc.replicates on a simulated arm (Sobol scramblings) and 1 on a pool
    (k-centre is deterministic); the deterministic ``grid`` 1."""
    if policy == "random" or (policy in ("spacefill", "planned") and src.kind == "sim"):
        return int(pc.replicates)
    return 1


def cells(pp: Prepared, out: Path, recompute: bool = False) -> tuple[dict, list, dict]:
    """Every cell of the study: per teacher the full grid, then per policy its replicates,
    teachers and budgets (the planned chain in order). Returns (cells by key, keys in order,
    {teacher: {budget: the planned rows of that round}})."""
    src, pc = pp.src, pp.pc
    n_full = len(_ok_rows(src.grid))
    budgets = sorted({int(b) for b in pc.budgets if 0 < int(b) < n_full})
    if not budgets:
        raise ValueError(f"{src.name}: no budget of {list(pc.budgets)} is below the {n_full} usable grid rows")
    b_max = max(budgets)
    run = _Runner(pp, out, recompute, b_max)
    full = grid_rows(src, n_full)
    fulls = {}
    for t in pc.teachers:
        theta, info = cell_teacher(src, full, t)
        same = next((k for k, d in fulls.items() if d == _theta_digest(theta)), None)
        if same is not None:
            run.alias(f"full_{t}", same, t, info)
        else:
            run.cell(f"full_{t}", "full", t, 0, n_full, full)
            fulls[f"full_{t}"] = _theta_digest(theta)
    planned = {}
    for policy in pc.policies:
        if policy in ("grid", "random", "spacefill"):
            for r in range(replicates_of(src, pc, policy)):
                design = (grid_rows(src, b_max) if policy == "grid" else
                          random_rows(src, b_max, r, pc.seed) if policy == "random" else
                          spacefill_rows(src, b_max, r, pc.seed))
                for t in pc.teachers:
                    for b in budgets:
                        run.cell(f"{policy}_{t}_r{r}_{b}", policy, t, r, b, first(design, b))
        elif policy == "planned":
            for r in range(replicates_of(src, pc, policy)):
                for t in pc.teachers:
                    planned.setdefault(t, {}).update(_planned_chain(run, src, pc, t, budgets, r))
        else:
            raise ValueError(f"unknown policy {policy!r}; known: {list(POLICIES)}")
    return run.done, run.order, planned


def _planned_chain(run: _Runner, src: Source, pc: PoseConfig, teacher: str, budgets: list, replicate: int) -> dict:
    """The planned policy's cells of one teacher and replicate: the space-filling start (the
    ``spacefill`` cell of that replicate, reused where it ran), then rounds of at most
    :data:`pkd_jax.experiment.acquisition.MAX_BATCH` rows (:meth:`_Runner.plan`) up to each
    budget, whose cell trains on the rows planned so far. Returns {budget: the rows recorded}
    for the first replicate (the plan's CSV and PNG)."""
    b_max = max(budgets)
    chosen = {"start": budgets[0], "index": []} if src.kind == "pool" else {
        "start": budgets[0], "q_rounds": [], "u_rounds": []}
    size, planned = budgets[0], {}
    while True:
        rows = planned_rows(src, chosen, pc.seed, replicate, b_max)
        recorded = ({"index": np.asarray(rows.index).tolist()} if src.kind == "pool"
                    else {"q": np.asarray(rows.sys.q, np.float64).tolist()})
        if size in budgets:
            key, same = f"planned_{teacher}_r{replicate}_{size}", f"spacefill_{teacher}_r{replicate}_{size}"
            if size == budgets[0] and same in run.done:
                run.alias(key, same, teacher, run.done[same]["teacher_info"], policy="planned")
            else:
                run.cell(key, "planned", teacher, replicate, size, rows)
            if replicate == 0:
                planned[size] = ({"index": recorded["index"]} if src.kind == "pool" else
                                 {"q": recorded["q"], "u": np.asarray(rows.sys.u, np.float64).tolist()})
        if size >= b_max:
            return planned
        k = min(MAX_BATCH, min(b for b in budgets if b > size) - size)
        nxt = run.plan(f"plan_{teacher}_r{replicate}_{size}", teacher, replicate, size, rows, recorded, k)
        if src.kind == "pool":
            chosen["index"] = chosen["index"] + nxt["index"]
        else:
            chosen["q_rounds"], chosen["u_rounds"] = chosen["q_rounds"] + [nxt["q"]], chosen["u_rounds"] + [nxt["u"]]
        size += k


# ------------------------------------------------------------------------------------ results
def reference_from_results(path: str | Path, arm: str) -> dict:
    """{split: {"value", "row", "source", "commit"}}: the full-grid ``selected`` row of a real-arm
    study's results.json (``sweeps/real_arm.py``) of the same arm, per test split."""
    r = read_real_results(path, arm)
    try:
        chosen = r["selection"]["chosen"]
        commit = (r.get("provenance") or {}).get("commit")
        return {k: {"value": float(t["selected"]["avg_mean"]), "row": chosen, "source": str(path), "commit": commit}
                for k, t in r["rrmse"].items() if "selected" in t}
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a real-arm study's results.json (no {e})") from None


def _errors(pred, s: Samples):
    return row_errors(pred, np.asarray(s.tau), np.asarray(s.mask))


def _groups(done: dict) -> dict:
    """{teacher: {policy: {budget: [keys by replicate]}}} of every budget cell."""
    by: dict = {}
    for key, c in done.items():
        if c["policy"] == "full":
            continue
        by.setdefault(c["teacher"], {}).setdefault(c["policy"], {}).setdefault(int(c["budget"]), []).append(
            (int(c["replicate"]), key))
    return {t: {pol: {b: [k for _, k in sorted(v)] for b, v in sorted(cur.items())} for pol, cur in pols.items()}
            for t, pols in by.items()}


def assemble(pp: Prepared, done: dict, out: Path, reference: dict | None = None) -> dict:
    """{split: {teacher: {"lines", "curves", "differences"}}}. Lines: the teacher (``PTM``; under
    ``rows`` the full grid's least squares), the full grid's PKD and seed ensemble, the reference
    ``selected`` row where given. Curves, per policy and budget: ``PKD`` (mean over replicates and
    seeds of one model's RRMSE), ``ensemble`` (mean over replicates of the seed ensemble's), under
    the ``rows`` teacher ``PTM`` (the B rows' teacher alone), with bootstrap intervals over
    replicates, test poses and seeds. Differences (paired over poses, seed index and, where both
    have as many, replicate): every policy minus the full grid, the policies of :data:`PAIRS`,
    and under ``rows`` each policy's rows - json teacher."""
    src, pc = pp.src, pp.pc
    by = _groups(done)
    source = {key: c.get("same_as", key) for key, c in done.items()}
    members = {k: member_predictions_of(out, k) for k in set(source.values())}     # each file read once
    teachers = {k: teacher_predictions_of(out, k) for k in set(source.values())}
    res = {}
    for k, s in src.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:
            continue
        errs = {}
        for key in done:
            p, tp = members[source[key]][k], teachers[source[key]][k]
            errs[key] = {"PKD": _errors(p, s), "ensemble": _errors(p.mean(0), s), "PTM": _errors(tp, s)}
        res[k] = {}
        for t in pc.teachers:
            full = f"full_{t}"
            lines = {"PTM": bootstrap_row(errs[full]["PTM"], pc.draws, seed=1),
                     "full-grid PKD": bootstrap_row(errs[full]["PKD"], pc.draws, seed=1),
                     "full-grid PKD ensemble": bootstrap_row(errs[full]["ensemble"], pc.draws, seed=1)}
            if reference and k in reference:
                lines["full-grid selected"] = {**reference[k], "ci95": None}
            kinds = ("PKD", "ensemble", "PTM") if t == "rows" else ("PKD", "ensemble")
            cur_of = by.get(t, {})
            curves = {pol: {str(b): {row: bootstrap_replicates([errs[x][row] for x in keys], pc.draws, seed=1)
                                     for row in kinds} for b, keys in cur.items()} for pol, cur in cur_of.items()}

            def diff(ka, kb, rows=("PKD", "ensemble")):
                return {row: bootstrap_replicates_difference([errs[x][row] for x in ka], [errs[x][row] for x in kb],
                                                             pc.draws, seed=2) for row in rows}

            diffs = {f"{pol} - full grid": {str(b): diff(keys, [full]) for b, keys in cur.items()}
                     for pol, cur in cur_of.items()}
            for x, y in PAIRS:
                if x in cur_of and y in cur_of:
                    diffs[f"{x} - {y}"] = {str(b): diff(cur_of[x][b], cur_of[y][b])
                                           for b in sorted(set(cur_of[x]) & set(cur_of[y]))}
            if t == "rows" and "json" in by:
                for pol, cur in cur_of.items():
                    other = by["json"].get(pol, {})
                    diffs[f"{pol}: rows - json teacher"] = {str(b): diff(keys, other[b]) for b, keys in cur.items()
                                                            if b in other}
            res[k][t] = {"lines": lines, "curves": curves, "differences": diffs}
    return res


def targets(split_res: dict, within: float = 0.5, compare_up_to: int = 512, need: int = 2,
            seconds_per_row: float = SECONDS_PER_ROW) -> dict:
    """The study's targets on one test split and teacher, whatever they show. Per opponent of
    the planner (``random``, ``spacefill``): the planned seed ensemble minus the opponent's at
    every budget <= ``compare_up_to`` (paired differences with their intervals), ``no_worse_everywhere``
    (every difference <= 0), ``better_with_interval_at`` (the budgets whose interval lies below
    0) and ``met`` (no worse everywhere and below 0 at ``need`` budgets at least). Per policy,
    ``smallest_budget_within``: the smallest budget whose ensemble minus the full grid's ensemble
    is at most ``within`` points (the paired difference, its interval, the recording time at
    ``seconds_per_row``), None if none is."""
    lines, diffs = split_res["lines"], split_res["differences"]
    out = {"reference": "full-grid PKD ensemble", "reference_value": lines["full-grid PKD ensemble"]["value"]}
    for opp in ("random", "spacefill"):
        d = {b: v["ensemble"] for b, v in diffs.get(f"planned - {opp}", {}).items() if int(b) <= compare_up_to}
        if d:
            better = [int(b) for b, v in d.items() if v["ci95"][1] < 0]
            worse = bool(any(v["value"] > 0 for v in d.values()))
            out[f"planned_vs_{opp}"] = {"differences": {b: {"value": v["value"], "ci95": v["ci95"]} for b, v in d.items()},
                                        "no_worse_everywhere": not worse, "better_with_interval_at": better,
                                        "met": bool(not worse and len(better) >= need)}
    smallest = {}
    for name, d in diffs.items():
        if not name.endswith(" - full grid"):
            continue
        hit = next(((b, v["ensemble"]) for b, v in sorted(d.items(), key=lambda x: int(x[0]))
                    if v["ensemble"]["value"] <= within), None)
        smallest[name[:-len(" - full grid")]] = None if hit is None else {
            "budget": int(hit[0]), "difference": hit[1]["value"], "ci95": hit[1]["ci95"],
            "recording_min": round(int(hit[0]) * seconds_per_row / 60, 1)}
    out["smallest_budget_within"] = smallest
    return out


def plot_budgets(png: Path, split_res: dict, title: str, seconds_per_row: float = SECONDS_PER_ROW) -> Path:
    """RRMSE against recorded rows (log scale), one curve per policy (the seed ensemble solid with
    its 95 % interval, the per-seed mean dashed, the rows' own teacher dash-dotted where there is
    one), the lines dotted; a top axis in hours of recording at ``seconds_per_row`` (a Figure,
    no pyplot state)."""
    fig = Figure(figsize=(7.5, 4.8))
    ax = fig.subplots()
    colours = {"grid": "C0", "random": "C1", "spacefill": "C2", "planned": "C3"}
    for pol, cur in split_res["curves"].items():
        b = np.asarray([int(x) for x in cur])
        ens = np.asarray([cur[x]["ensemble"]["value"] for x in cur])
        lo = np.asarray([cur[x]["ensemble"]["ci95"][0] for x in cur])
        hi = np.asarray([cur[x]["ensemble"]["ci95"][1] for x in cur])
        per = np.asarray([cur[x]["PKD"]["value"] for x in cur])
        c = colours.get(pol, None)
        ax.plot(b, ens, "-o", c=c, ms=4, label=f"{pol} (seed ensemble)")
        ax.fill_between(b, lo, hi, color=c, alpha=0.15, lw=0)
        ax.plot(b, per, "--", c=c, lw=1, alpha=0.8, label=f"{pol} (PKD, mean over seeds)")
        if all("PTM" in cur[x] for x in cur):
            ax.plot(b, [cur[x]["PTM"]["value"] for x in cur], "-.", c=c, lw=0.8, alpha=0.7,
                    label=f"{pol} (its rows' teacher)")
    for i, (name, ln) in enumerate(split_res["lines"].items()):
        ax.axhline(ln["value"], ls=":", c=f"C{4 + i}", lw=1.2, label=f"{name} {ln['value']:.1f} %")
    ax.set_xscale("log", base=2)
    ticks = sorted({int(b) for cur in split_res["curves"].values() for b in cur})
    ax.set_xticks(ticks, [f"{b}\n{b * seconds_per_row / 3600:.2g} h" for b in ticks])
    ax.minorticks_off()
    ax.set_xlabel(f"recorded rows (recording time at {seconds_per_row:.2f} s a row)")
    ax.set_ylabel("avg RRMSE over joints (%)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    return Path(png)


def _ci(v: dict) -> str:
    return f"[{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}]"


def report(results: dict, out: Path) -> str:
    """results.json, results.csv (commit in its first line), one PNG per test split and teacher,
    table.txt."""
    atomic_write_json(out / "results.json", results)
    sec = results["config"]["seconds_per_row"]
    rows = [["split", "teacher", "policy", "rows", "row", "value", "ci95_lo", "ci95_hi", "replicates", "recording_h"]]
    lines = [f"{results['arm']}: avg RRMSE % on the test splits against distinct recorded rows "
             f"({results['config']['seeds']} seeds on the same rows per cell, {results['config']['replicates']} "
             f"replicates of the random rows; 95 % bootstrap intervals over replicates, poses and seeds); "
             f"per policy and budget: ensemble (PKD) [the rows' teacher]"]
    for k, per_teacher in results["splits"].items():
        for t, r in per_teacher.items():
            lines.append(f"  {k}, teacher {t}: " + ", ".join(f"{n} {v['value']:.1f}" for n, v in r["lines"].items()))
            for n, v in r["lines"].items():
                rows.append([k, t, n, "", "line", v["value"], *(v["ci95"] or ["", ""]), "", ""])
            for pol, cur in r["curves"].items():
                for b, v in cur.items():
                    for row, x in v.items():
                        rows.append([k, t, pol, b, row, x["value"], *x["ci95"], x["replicates"],
                                     round(int(b) * sec / 3600, 3)])
                lines.append(f"    {pol:>9}: " + "  ".join(
                    f"{b}: {v['ensemble']['value']:.1f} ({v['PKD']['value']:.1f})"
                    + (f" [{v['PTM']['value']:.1f}]" if "PTM" in v else "") for b, v in cur.items()))
            for name, d in r["differences"].items():
                lines.append(f"    {name} (ensemble): " + "  ".join(
                    f"{b}: {v['ensemble']['value']:+.1f} {_ci(v['ensemble'])}" for b, v in d.items()))
            tg = results["targets"].get(k, {}).get(t, {})
            if tg.get("smallest_budget_within"):
                lines.append("    smallest budget within 0.5 of the full-grid PKD ensemble: " + "; ".join(
                    f"{p} " + ("none" if v is None else f"{v['budget']} ({v['difference']:+.1f} "
                                                         f"[{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}], "
                                                         f"{v['recording_min']:.0f} min)")
                    for p, v in tg["smallest_budget_within"].items()))
            for opp in ("random", "spacefill"):
                if f"planned_vs_{opp}" in tg:
                    v = tg[f"planned_vs_{opp}"]
                    lines.append(f"    target: planned no worse than {opp} at every budget <= 512 and below it with "
                                 f"the interval at 2 budgets: {'met' if v['met'] else 'missed'} (interval below 0 at "
                                 f"{v['better_with_interval_at'] or 'no budget'})")
            plot_budgets(out / f"pose_efficiency_{k}_{t}.png", r,
                         f"{results['arm']}: test split {k}, teacher {t}, PKD by recording policy", sec)
    for key, tm in results["timing"].items():
        lines.append(f"  time {key:>22}: compile {tm['compile_s']:.1f} s, run {tm['run_s']:.1f} s")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    return write_table(out, lines)


def _cell_summary(c: dict) -> dict:
    keep = ("policy", "teacher", "replicate", "budget", "distinct_rows", "teacher_info", "same_as")
    return {f: c[f] for f in keep if f in c}


def run_source(src: Source, pc: PoseConfig, out: str | Path, argv=None, recompute: bool = False,
               reference: dict | None = None) -> dict:
    """The whole study on one source (``pc``'s source fields other than ``seconds_per_row`` are
    not used): cells (resumable, ``out/cells``) -> intervals -> report, plus the planned rows of
    the smallest budgets per teacher as a CSV (degrees) and a PNG. ``reference``:
    :func:`reference_from_results`. Returns the results dict (also ``out/results.json``)."""
    pc = pc.validate()
    seconds_per_row = pc.seconds_per_row
    t0 = time.time()
    prov = provenance(argv, src.inputs)   # taken at the start: the code this run loaded
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pp = prepare(src, pc)
    done, order, planned = cells(pp, out, recompute)
    splits = assemble(pp, done, out, reference)
    results = {"arm": src.name, "kind": src.kind, "splits": splits,
               "targets": {k: {t: targets(v, seconds_per_row=seconds_per_row) for t, v in per.items()}
                           for k, per in splits.items()},
               "cells": {k: _cell_summary(c) for k, c in done.items()},
               "timing": {k: done[k]["timing"] for k in order},
               "stop_epoch": {k: done[k]["stop_epoch"] for k in order},
               "config": {**pp.base, **pc._asdict(), "ptm": src.ptm_info, "seconds_per_row": seconds_per_row,
                          "pool_rows": len(_ok_rows(src.grid)), "tests": list(src.tests),
                          "replicates_per_policy": {p: replicates_of(src, pc, p) for p in pc.policies},
                          "device": str(jax.devices()[0])},
               "cell_commits": cell_commits(done)}
    for t, per in planned.items():
        for b, rec in sorted(per.items())[:3]:
            if src.kind == "pool":
                idx = np.asarray(rec["index"], np.int64)
                q, u = np.asarray(src.grid.q, np.float64)[idx], np.asarray(src.grid.u, np.float64)[idx]
            else:
                q, u = np.asarray(rec["q"], np.float64), np.asarray(rec["u"], np.float64)
            write_plan(out / f"planned_{t}_{b}.csv", q, u,
                       f"{src.name}: the planned policy's {b} rows under the {t} teacher, in planning order")
            plot_plan(out / f"planned_{t}_{b}.png", np.asarray(src.grid.q, np.float64), q, src.limits,
                      f"{src.name}: the planned {b} rows, teacher {t} (grey: the grid)")
    results["wall_s"] = round(time.time() - t0, 1)
    results["provenance"] = prov
    report(results, out)
    progress(f"{src.name}: done in {time.time() - t0:.0f} s")
    return results


def study_arms(cfg: PoseConfig) -> tuple[list, dict]:
    """(the arms of a study in order, {arm: its --real-results file}): ``cfg.arms`` (default: the
    twin and every arm folder under ``cfg.data_dir`` with a gc json); ValueError naming an arm
    without a folder or a reference file of an arm not studied."""
    data = Path(cfg.data_dir)
    arms = list(cfg.arms) if cfg.arms else ["twin", *_json_arms(data)]
    for arm in arms:
        require(arm == "twin" or (data / arm).is_dir(), f"--arms {arm}: no folder {data / arm}")
    refs = real_references(cfg.real_results)
    unknown = sorted(set(refs) - set(arms))
    require(not unknown, f"--real-results for {unknown}, which are not among --arms {arms}")
    return arms, refs


def _json_arms(data: Path) -> list:
    """The arm folders under ``data`` with a dVRK gc json, sorted."""
    return sorted(p.name for p in data.iterdir() if p.is_dir() and list((p / "real").glob("gc-*.json"))) \
        if data.is_dir() else []


def run(cfg: PoseConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The study of a Config (validated here) over its arms (:func:`study_arms`): the twin
    (:func:`twin_source`, its grid in the recording pattern of the first arm with a gc json under
    ``data_dir``) and the real arms (:func:`real_source`), each :func:`run_source` into
    ``out/<arm>``; ``out/summary.json`` gathers their targets. ``run(PoseConfig.quick(arms=("twin",)),
    "results/pose_quick")``. Returns the summary {arm: {"targets", "wall_s", "device"}}."""
    cfg = cfg.validate()
    arms, refs = study_arms(cfg)
    data, out = Path(cfg.data_dir), Path(out)
    summary = {}
    for arm in arms:
        if arm == "twin":
            real = _json_arms(data)
            src = twin_source(data / real[0] if real else None, seed=cfg.seed, n_candidates=cfg.candidates)
        else:
            src = real_source(data / arm)
        ref = reference_from_results(refs[arm], src.name) if arm in refs else None
        r = run_source(src, cfg, out / arm, argv=argv, recompute=recompute, reference=ref)
        summary[arm] = {"targets": r["targets"], "wall_s": r["wall_s"], "device": r["config"]["device"]}
    atomic_write_json(out / "summary.json", summary)
    progress(f"summary: {out / 'summary.json'}")
    return summary


__all__ = ["BUDGETS", "bootstrap_members", "DATA_DIR", "PAIRS", "POLICIES", "PoseConfig", "SECONDS_PER_ROW", "Source", "TEACHERS",
           "assemble", "cell_teacher", "cells", "distinct_rows", "first", "grid_index_rows", "grid_rows",
           "members_path", "plan_round", "planned_rows", "plot_budgets", "prepare", "random_rows",
           "real_references", "real_source", "reference_from_results", "replicates_of", "run", "run_source",
           "spacefill_rows", "study_arms", "targets", "teacher_predictions_of", "teacher_samples", "twin_source",
           "walk_pattern"]
