"""How many poses to record, and which: test RRMSE against the number of recorded rows for three
recording policies (docs/pose-efficiency.md).

- ``grid``: the dVRK / paper grid in its recording order, the first B rows of ``uniform/N4``;
- ``random``: B rows at random (per seed, nested: a larger budget adds rows to a smaller one's);
- ``planned``: rounds. The first budget is the teacher-only D-optimal design on the teacher's
  identification regressor (eq. 20, :func:`pkd_jax.experiment.pose_planning.d_optimal`); before
  each larger budget, the previous round's seed ensemble scores every candidate not yet
  recorded by its predictive spread (member disagreement plus the student-teacher gap,
  :mod:`pkd_jax.experiment.uncertainty`), per joint relative to the teacher's RMS torque, and
  :func:`pkd_jax.experiment.pose_planning.greedy_batch` records the next rows, spread out.

Two sources of rows (:class:`Source`):

- a real arm, pool-based (:func:`real_source`): the candidates are the rows of its ``uniform/N4``
  recording (each grid configuration with the direction it was recorded in); to record a row is
  to read it. The validation and test splits are other recordings and never candidates;
- the twin MTM (:func:`twin_source`): the grid is a real arm's grid pattern replayed on the
  twin; random and planned rows lie anywhere inside the limits (planned: among
  ``n_candidates`` poses drawn inside the limits, each joint approached from the direction the
  planner chooses), measured by simulation with the twin's noise.

One cell is one policy at one budget: the paper's PKD (the real-arm protocol
:data:`pkd_jax.experiment.protocols.REAL`, its reference schedule), every seed in one vmapped
training call, early stopping on the even rows of the validation split; per test split the
per-seed RRMSE and the seed ensemble's (the mean prediction). The teacher is the same in
every cell: the arm's dVRK json (the dVRK tool's own recording), else the least-squares PTM
of the full grid with order and ridge chosen on the early-stopping rows. The members'
predictions on the test splits are kept beside the cell for the bootstrap intervals.

    from pkd_jax.studies import pose_efficiency as pe
    src = pe.real_source("../shared/data/dfnn4gcc/MTML_34863")
    results = pe.run(src, pe.PoseConfig(), "results/pose_efficiency/MTML_34863")
"""
from __future__ import annotations

import io
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from pkd_jax.arms.recorded_grid import grid_pattern, measure_poses, sim_sets
from pkd_jax.arms.registry import load_named
from pkd_jax.core.files import read_json
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.core.train import config_record
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.experiment.digests import array_digest, json_digest, splits_digest
from pkd_jax.experiment.intervals import DEFAULT_DRAWS, bootstrap_difference, bootstrap_row, row_errors
from pkd_jax.experiment.learners import cell_spec, learner, train_grid
from pkd_jax.experiment.pose_planning import (candidate_pool, d_optimal, ensemble_spread_fn, greedy_batch,
                                              member_predictions, plot_plan, pose_scores, teacher_predictions,
                                              write_plan)
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.runner import describe_timing, repeat
from pkd_jax.experiment.store import (CellStore, atomic_write_bytes, atomic_write_csv, atomic_write_json, cell_commits,
                                      commit_comment, progress, provenance, run_cells, write_table)
from pkd_jax.experiment.uncertainty import ensemble_spread
from pkd_jax.recordings.dfnn4gcc import REVOLUTE, ArmData, load_arm_dir
from pkd_jax.recordings.quality import check_arm, exclude
from pkd_jax.recordings.splits import pick_splits, training_split, validation_roles
from pkd_jax.studies.sim_arms import arm_inputs
from pkd_jax.teacher.mlse4pol import from_dvrk_json, identify_on_valid, ptm_predict, sample_ptm

POLICIES = ("grid", "random", "planned")
BUDGETS = (32, 64, 128, 256, 512, 2048)
"""Recorded rows per cell (the full grid, 8192 rows on the MTMs, is one more cell, "full")."""
SECONDS_PER_ROW = 4 * 3600 / (8192 + 600)
"""Recording time per row (s) for the saving figure: the paper's protocol, about four hours for
the grid walked out and back (8192 rows) and some 600 random poses, about 1.6 s a row."""
CELL_FORMAT = 1


class PoseConfig(NamedTuple):
    """One pose-efficiency study (the options of ``sweeps/pose_efficiency.py``)."""

    seeds: int = 10
    budgets: tuple = BUDGETS
    policies: tuple = POLICIES
    T_p: int = 30000
    max_epochs: int = 2000
    group: object = "auto"          # members in lock-step groups (train_many); None: one vmapped call
    draws: int = DEFAULT_DRAWS      # bootstrap replicates
    seed: int = 0                   # random rows, the twin's data and candidates

    @classmethod
    def quick(cls) -> "PoseConfig":
        """The smoke-run preset: 2 seeds, budgets 32 and 64, 2000 teacher samples, 150 epochs."""
        return cls(seeds=2, budgets=(32, 64), T_p=2000, max_epochs=150, draws=200)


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
    """The recorded rows of one cell: (seeds, B, n) arrays (the same rows for every seed except
    under the random policy) and, for a pool, their row indices (seeds, B)."""

    sys: Samples
    index: np.ndarray | None


def _take(s: Samples, idx) -> Samples:
    idx = np.asarray(idx)
    return Samples(*(jnp.asarray(np.asarray(x)[idx]) for x in s))


def _concat(a: Samples, b: Samples) -> Samples:
    return Samples(*(jnp.concatenate([x, y]) for x, y in zip(a, b)))


def _stack(sets) -> Samples:
    return Samples(*(jnp.stack(xs) for xs in zip(*sets)))


def grid_rows(src: Source, b: int, seeds: int) -> Rows:
    """The first ``b`` usable rows of the grid in recording order (every seed the same)."""
    idx = _ok_rows(src.grid)[:b]
    return Rows(repeat(_take(src.grid, idx), seeds), np.broadcast_to(idx, (seeds, len(idx))))


def random_rows(src: Source, b: int, seeds: int, seed: int, b_max: int) -> Rows:
    """Per seed s, the first ``b`` of ``b_max`` random rows (nested over budgets): a pool's rows
    in a random order of ``numpy.random.default_rng([seed, s])``; a simulated arm's poses
    uniform inside the limits with random directions, measured once at ``b_max``."""
    if src.kind == "pool":
        ok = _ok_rows(src.grid)
        idx = np.stack([np.random.default_rng([seed, s]).permutation(ok)[:b] for s in range(seeds)])
        return Rows(_stack([_take(src.grid, i) for i in idx]), idx)
    sets = []
    for s in range(seeds):
        k = jax.random.fold_in(jax.random.PRNGKey(seed + 3), s)
        kq, ku, kn = jax.random.split(k, 3)
        q = sample_q(kq, b_max, src.limits)
        u = sample_u(ku, b_max, int(q.shape[1]))
        sets.append(_take(src.measure(q, u, kn), np.arange(b)))
    return Rows(_stack(sets), None)


def _rms_weight(src: Source, q, u) -> np.ndarray:
    """1 / RMS of the teacher's torque per joint over the candidates: a joint's spread counts
    relative to its torques, as its error counts in the RRMSE."""
    t = teacher_predictions(src.theta, q, u)
    return 1.0 / np.maximum(np.sqrt((t ** 2).mean(0)), 1e-12)


def planned_start(src: Source, b: int) -> dict:
    """The first planned round: the teacher-only D-optimal ``b`` rows (pool: among the usable grid
    rows, their recorded direction fixed; sim: among the candidates, directions chosen)."""
    if src.kind == "pool":
        ok = _ok_rows(src.grid)
        des = d_optimal(np.asarray(src.grid.q, np.float64)[ok], b, cand_u=np.asarray(src.grid.u, np.float64)[ok])
        return {"index": ok[des.index].tolist(), "log_det": des.log_det[[0, -1]].tolist()}
    des = d_optimal(src.candidates, b)
    return {"q": src.candidates[des.index].tolist(), "u": des.u.tolist(), "log_det": des.log_det[[0, -1]].tolist()}


def planned_next(src: Source, res, recorded: dict, k: int) -> dict:
    """The next ``k`` planned rows from the trained members ``res`` (a vmapped TrainResult) and
    the rows ``recorded`` so far ({"index"} or {"q", "u"})."""
    if src.kind == "pool":
        ok = _ok_rows(src.grid)
        left = np.setdiff1d(ok, np.asarray(recorded["index"], np.int64))
        q, u = (np.asarray(x, np.float64)[left] for x in (src.grid.q, src.grid.u))
        preds = member_predictions(res.params, res.stats, REVOLUTE, q, u)
        _, spread = ensemble_spread(preds, teacher_predictions(src.theta, q, u))
        score = (spread * _rms_weight(src, q, u)).max(-1)
        rec_q = np.asarray(src.grid.q, np.float64)[np.asarray(recorded["index"], np.int64)]
        pick, _ = greedy_batch(q, score, k, src.limits, rec_q)
        return {"index": left[pick].tolist(), "score_max": float(score.max())}
    rec_q = np.asarray(recorded["q"], np.float64)
    taken = {tuple(r) for r in rec_q.round(12).tolist()}
    left = np.asarray([i for i, c in enumerate(src.candidates.round(12).tolist()) if tuple(c) not in taken])
    cand = src.candidates[left]
    sp = ensemble_spread_fn(res.params, res.stats, REVOLUTE, teacher=src.theta)(cand)
    w = _rms_weight(src, cand, np.ones_like(cand))
    score, u = pose_scores(sp, "max", w)
    pick, _ = greedy_batch(cand, score, k, src.limits, rec_q)
    return {"q": cand[pick].tolist(), "u": u[pick].tolist(), "score_max": float(score.max())}


def planned_rows(src: Source, chosen: dict, seeds: int, seed: int) -> Rows:
    """The planned rows so far as a recording: pool rows read, simulated rows measured (round r
    with key ``fold_in(PRNGKey(seed + 4), r)``, so a resumed chain measures the same rows)."""
    if src.kind == "pool":
        idx = np.asarray(chosen["index"], np.int64)
        return Rows(repeat(_take(src.grid, idx), seeds), np.broadcast_to(idx, (seeds, len(idx))))
    parts = []
    for r, (q, u) in enumerate(zip(chosen["q_rounds"], chosen["u_rounds"])):
        parts.append(src.measure(np.asarray(q, np.float32), np.asarray(u, np.float32),
                                 jax.random.fold_in(jax.random.PRNGKey(seed + 4), r)))
    rows = parts[0]
    for p in parts[1:]:
        rows = _concat(rows, p)
    return Rows(repeat(rows, seeds), None)


# ------------------------------------------------------------------------------------ cells
class Prepared(NamedTuple):
    src: Source
    pc: PoseConfig
    spec: tuple
    init_keys: jax.Array
    ptm_sets: Samples
    base: dict


def prepare(src: Source, pc: PoseConfig) -> Prepared:
    """The learner's spec and every seed's initialisation key and teacher samples (as the
    real-arm study draws them: seed s -> PRNGKey(s) split into the two)."""
    cfg, hp, grid = spec = cell_spec(learner("PKD"), REAL, revolute=REVOLUTE, max_epochs=pc.max_epochs, beyond=False,
                                     T_p=pc.T_p)
    keys = jax.vmap(jax.random.PRNGKey)(np.arange(pc.seeds))
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, src.theta, pc.T_p, src.limits))(ptm_keys)
    base = {"arm": src.name, "kind": src.kind, "seeds": pc.seeds, "T_p": pc.T_p, "max_epochs": pc.max_epochs,
            "learner": "PKD", "cfg": config_record(cfg), "hyper": hp, "grid": grid, "ptm": src.ptm_info,
            "cell_format": CELL_FORMAT}
    return Prepared(src, pc, spec, init_keys, ptm_sets, base)


def members_path(out: Path, key: str) -> Path:
    """Where a cell keeps its members' test predictions (seeds, N, n) per split (the intervals)."""
    return Path(out) / "members" / f"{key}.npz"


def _rows_digest(rows: Rows) -> str:
    return array_digest(*(np.asarray(x) for x in rows.sys))


def _padded(s: Samples, n: int) -> Samples:
    """(seeds, B, n) rows padded to ``n`` rows with mask 0 (copies of row 0): every budget's cell
    then has one shape, so one compiled training program serves them all (a change of
    execution, not of the training: rows of mask 0 weigh nothing, also in the statistics)."""
    b = int(s.q.shape[1])
    if b >= n:
        return s
    idx = np.concatenate([np.arange(b), np.zeros(n - b, np.int64)])
    m = jnp.concatenate([s.mask, jnp.zeros((s.mask.shape[0], n - b), s.mask.dtype)], axis=1)
    return Samples(s.q[:, idx], s.u[:, idx], s.tau[:, idx], m)


def train_cell(pp: Prepared, rows: Rows, out: Path, key: str, pad_to: int = 0):
    """Every seed on its rows (padded to ``pad_to`` rows, :func:`_padded`) in one vmapped call;
    (cell dict, TrainResult). The members' predictions on every test split go to
    :func:`members_path` (its digest into the cell)."""
    src, pc = pp.src, pp.pc
    cfg, hp, grid = pp.spec
    err, _, pred, res, t = train_grid(cfg, hp, grid, pp.init_keys, _padded(rows.sys, pad_to), repeat(src.valid, pc.seeds),
                                    src.tests, REVOLUTE, pp.ptm_sets, group=pc.group)
    preds = {k: np.asarray(pred[k][:, 0], np.float32) for k in src.tests}
    buf = io.BytesIO()
    np.savez(buf, **{f"pred_{k}": v for k, v in preds.items()})
    atomic_write_bytes(members_path(out, key), buf.getvalue())
    cell = {"rows": int(rows.sys.q.shape[1]), "rows_digest": _rows_digest(rows),
            "members_digest": array_digest(*preds.values()),
            "rrmse": {k: {"per_seed": (100 * err[k][:, 0]).round(4).tolist(),
                          "ensemble": (100 * np.asarray(rrmse(jnp.asarray(p.mean(0)), src.tests[k].tau,
                                                              src.tests[k].mask))).round(4).tolist()}
                      for k, p in preds.items()},
            "timing": t, "stop_epoch": np.asarray(res.stop_epoch).tolist()}
    if rows.index is not None:
        cell["index_first_seed"] = np.asarray(rows.index[0]).tolist()
    progress(f"{key}: {describe_timing(t)}; " + ", ".join(
        f"{k} PKD {np.mean(np.asarray(v['per_seed']).mean(-1)):.1f} %, ensemble {np.mean(v['ensemble']):.1f} %"
        for k, v in cell["rrmse"].items()))
    return cell, res


def member_predictions_of(out: Path, key: str) -> dict:
    """{split: (seeds, N, n)} of a cell (:func:`members_path`)."""
    with np.load(members_path(out, key)) as z:
        return {k[5:]: z[k] for k in z.files if k.startswith("pred_")}


def _members_ok(out: Path, key: str, cell: dict) -> bool:
    p = members_path(out, key)
    if not p.exists():
        return False
    try:
        return array_digest(*member_predictions_of(out, key).values()) == cell.get("members_digest")
    except (OSError, ValueError, KeyError):
        return False


class _Runner:
    """The resumable cell loop of one study: a cell is reused only with the same configuration,
    inputs and rows, and with its members file intact (else recomputed, never trusted)."""

    def __init__(self, pp: Prepared, out: Path, recompute: bool, pad_to: int = 0):
        self.pp, self.out, self.recompute, self.pad_to = pp, Path(out), recompute, pad_to
        self.store = CellStore(out, pp.src.inputs)
        self.prov = provenance()       # the code this process loaded, for every cell it computes
        self.done: dict = {}
        self.order: list = []

    def cell(self, key: str, policy: str, budget: int, rows: Rows, after: Callable | None = None) -> dict:
        conf = {**self.pp.base, "policy": policy, "budget": int(budget), "rows": _rows_digest(rows)}
        old, _ = self.store.lookup(key, conf)
        if old is not None and not _members_ok(self.out, key, old):
            progress(f"{key}: its members file is missing or does not match the cell; recomputing")
            self.store.path(key).unlink(missing_ok=True)

        def compute(_k):
            cell, res = train_cell(self.pp, rows, self.out, key, self.pad_to if key != "full" else 0)
            if after is not None:
                cell.update(after(res))
            return cell

        got = run_cells(self.store, [(key, conf)], compute,
                        lambda _k: f"{self.pp.pc.seeds} seeds on {rows.sys.q.shape[1]} {policy} rows in one jitted call",
                        recompute=self.recompute, prov=self.prov)
        self.done.update(got)
        self.order.append(key)
        return got[key]


def cells(pp: Prepared, out: Path, recompute: bool = False) -> tuple[dict, list, dict]:
    """Every cell of the study: the full grid, then per policy its budgets (the planned chain
    in order). Returns (cells by key, keys in order, the planned rows of every round)."""
    src, pc = pp.src, pp.pc
    n_full = len(_ok_rows(src.grid))
    budgets = sorted({int(b) for b in pc.budgets if 0 < int(b) < n_full})
    if not budgets:
        raise ValueError(f"{src.name}: no budget of {list(pc.budgets)} is below the {n_full} usable grid rows")
    run = _Runner(pp, out, recompute, max(budgets))
    run.cell("full", "grid", n_full, grid_rows(src, n_full, pc.seeds))
    planned = {}
    for policy in pc.policies:
        if policy == "grid":
            for b in budgets:
                run.cell(f"grid_{b}", "grid", b, grid_rows(src, b, pc.seeds))
        elif policy == "random":
            for b in budgets:
                run.cell(f"random_{b}", "random", b, random_rows(src, b, pc.seeds, pc.seed, max(budgets)))
        elif policy == "planned":
            start = planned_start(src, budgets[0])
            chosen = ({"index": start["index"]} if src.kind == "pool"
                      else {"q_rounds": [start["q"]], "u_rounds": [start["u"]]})
            for i, b in enumerate(budgets):
                rows = planned_rows(src, chosen, pc.seeds, pc.seed)
                recorded = ({"index": chosen["index"]} if src.kind == "pool"
                            else {"q": sum(chosen["q_rounds"], []), "u": sum(chosen["u_rounds"], [])})
                nxt = budgets[i + 1] - b if i + 1 < len(budgets) else 0
                after = (lambda res, rec=recorded, k=nxt: {"next": planned_next(src, res, rec, k)}) if nxt else None
                c = run.cell(f"planned_{b}", "planned", b, rows, after)
                planned[b] = recorded
                if nxt:
                    if src.kind == "pool":
                        chosen = {"index": chosen["index"] + c["next"]["index"]}
                    else:
                        chosen = {"q_rounds": chosen["q_rounds"] + [c["next"]["q"]],
                                  "u_rounds": chosen["u_rounds"] + [c["next"]["u"]]}
        else:
            raise ValueError(f"unknown policy {policy!r}; known: {list(POLICIES)}")
    return run.done, run.order, planned


# ------------------------------------------------------------------------------------ results
def reference_from_results(path: str | Path, arm: str) -> dict:
    """{split: {"value", "row", "source", "commit"}}: the full-grid ``selected`` row of a real-arm
    study's results.json (``sweeps/real_mtm.py``) of the same arm, per test split."""
    r = read_json(path, "--real-results")
    if not isinstance(r, dict):
        raise ValueError(f"{path}: not a real-arm study's results.json (not a JSON object)")
    if r.get("arm") != arm:
        raise ValueError(f"{path} holds the results of {r.get('arm')!r}, not of {arm!r}")
    try:
        chosen = r["selection"]["chosen"]
        commit = (r.get("provenance") or {}).get("commit")
        return {k: {"value": float(t["selected"]["avg_mean"]), "row": chosen, "source": str(path), "commit": commit}
                for k, t in r["rrmse"].items() if "selected" in t}
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a real-arm study's results.json (no {e})") from None


def _errors(pred, s: Samples):
    return row_errors(pred, np.asarray(s.tau), np.asarray(s.mask))


def assemble(pp: Prepared, done: dict, out: Path, reference: dict | None = None) -> dict:
    """Per test split: the lines (the PTM, the full grid's PKD and seed ensemble, the reference
    ``selected`` row where given), every policy's curve (PKD: mean over seeds; ensemble: the
    seeds' mean prediction) with bootstrap intervals over test poses (and seeds), and the
    paired differences planned - random, planned - grid, random - grid and every policy minus
    the full grid at every budget."""
    src, pc = pp.src, pp.pc
    by = {}
    for key, c in done.items():
        if key != "full":
            pol, b = key.rsplit("_", 1)
            by.setdefault(pol, {})[int(b)] = key
    res = {}
    members = {key: member_predictions_of(out, key) for key in done}   # each file read once
    for k, s in src.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:
            continue
        preds = {key: m[k] for key, m in members.items()}
        errs = {key: {"PKD": _errors(p, s), "ensemble": _errors(p.mean(0), s)} for key, p in preds.items()}
        ptm = np.asarray(ptm_predict(src.theta, s.q, s.u))
        lines = {"PTM": bootstrap_row(_errors(ptm, s), pc.draws, seed=1),
                 "full-grid PKD": bootstrap_row(errs["full"]["PKD"], pc.draws, seed=1),
                 "full-grid PKD ensemble": bootstrap_row(errs["full"]["ensemble"], pc.draws, seed=1)}
        if reference and k in reference:
            lines["full-grid selected"] = {**reference[k], "ci95": None}
        curves = {pol: {str(b): {row: bootstrap_row(errs[key][row], pc.draws, seed=1) for row in ("PKD", "ensemble")}
                        for b, key in sorted(keys.items())} for pol, keys in by.items()}
        diffs = {f"{pol} - full grid": {str(b): {row: bootstrap_difference(errs[key][row], errs["full"][row], pc.draws,
                                                                          seed=2) for row in ("PKD", "ensemble")}
                                        for b, key in sorted(keys.items())} for pol, keys in by.items()}
        for a, other in (("planned", "random"), ("planned", "grid"), ("random", "grid")):
            if a in by and other in by:
                diffs[f"{a} - {other}"] = {
                    str(b): {row: bootstrap_difference(errs[by[a][b]][row], errs[by[other][b]][row], pc.draws,
                                                       seed=2) for row in ("PKD", "ensemble")}
                    for b in sorted(set(by[a]) & set(by[other]))}
        res[k] = {"lines": lines, "curves": curves, "differences": diffs}
    return res


def targets(split_res: dict, within: float = 0.5, small: int = 128, compare_up_to: int = 256) -> dict:
    """The study's targets on one test split, whatever they show: (1) the planned ensemble within
    ``within`` points of the full-grid reference (the ``selected`` row where given, else the
    full-grid PKD ensemble) with <= ``small`` rows; (2) planned no worse than random at every
    budget <= ``compare_up_to`` (the difference <= 0), (3) with the interval of the difference
    below 0 at one budget at least. Also, per policy, the smallest budget whose seed ensemble is
    within ``within`` points of the full grid's (``smallest_budget_within``, None if none is)."""
    lines, curves = split_res["lines"], split_res["curves"]
    ref_name = "full-grid selected" if "full-grid selected" in lines else "full-grid PKD ensemble"
    ref = lines[ref_name]["value"]
    out = {"reference": ref_name, "reference_value": ref}
    if "planned" in curves:
        small_b = [b for b in curves["planned"] if int(b) <= small]
        if small_b:
            best = min(small_b, key=lambda b: curves["planned"][b]["ensemble"]["value"])
            gap = curves["planned"][best]["ensemble"]["value"] - ref
            out["planned_within"] = {"budget": int(best), "value": curves["planned"][best]["ensemble"]["value"],
                                     "minus_reference": round(gap, 3), "met": bool(gap <= within)}
    full = lines["full-grid PKD ensemble"]["value"]
    out["smallest_budget_within"] = {
        pol: next((int(b) for b in sorted(cur, key=int) if cur[b]["ensemble"]["value"] - full <= within), None)
        for pol, cur in curves.items()}
    d = split_res["differences"].get("planned - random", {})
    ds = {b: v["ensemble"] for b, v in d.items() if int(b) <= compare_up_to}
    if ds:
        out["planned_vs_random"] = {
            "differences": {b: {"value": v["value"], "ci95": v["ci95"]} for b, v in ds.items()},
            "no_worse_everywhere": bool(all(v["value"] <= 0 for v in ds.values())),
            "better_with_interval_at": [int(b) for b, v in ds.items() if v["ci95"][1] < 0]}
    return out


def plot_budgets(png: Path, split_res: dict, title: str, seconds_per_row: float = SECONDS_PER_ROW) -> Path:
    """RRMSE against recorded rows (log scale), one curve per policy (the seed ensemble solid with
    its 95 % interval, the per-seed mean dashed), the lines dotted; a top axis in hours of
    recording at ``seconds_per_row`` (a Figure, no pyplot state)."""
    fig = Figure(figsize=(7.5, 4.8))
    ax = fig.subplots()
    colours = {"grid": "C0", "random": "C1", "planned": "C3"}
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


def report(results: dict, out: Path) -> str:
    """results.json, results.csv (commit in its first line), one PNG per test split, table.txt."""
    atomic_write_json(out / "results.json", results)
    sec = results["config"]["seconds_per_row"]
    rows = [["split", "policy", "rows", "row", "value", "ci95_lo", "ci95_hi", "recording_h"]]
    lines = [f"{results['arm']}: avg RRMSE % on the test splits against recorded rows "
             f"({results['config']['seeds']} seeds; 95 % bootstrap intervals over poses and seeds)"]
    for k, r in results["splits"].items():
        lines.append(f"  {k}: " + ", ".join(f"{n} {v['value']:.1f}" for n, v in r["lines"].items()))
        for n, v in r["lines"].items():
            rows.append([k, n, "", "line", v["value"], *(v["ci95"] or ["", ""]), ""])
        for pol, cur in r["curves"].items():
            for b, v in cur.items():
                for row in ("PKD", "ensemble"):
                    rows.append([k, pol, b, row, v[row]["value"], *v[row]["ci95"], round(int(b) * sec / 3600, 3)])
            lines.append(f"    {pol:>8}: " + "  ".join(
                f"{b}: {v['ensemble']['value']:.1f} ({v['PKD']['value']:.1f})" for b, v in cur.items()))
        for name, d in r["differences"].items():
            lines.append(f"    {name} (ensemble): " + "  ".join(
                f"{b}: {v['ensemble']['value']:+.1f} [{v['ensemble']['ci95'][0]:+.1f}, {v['ensemble']['ci95'][1]:+.1f}]"
                for b, v in d.items()))
        t = results["targets"].get(k, {})
        if "planned_within" in t:
            w = t["planned_within"]
            lines.append(f"    target: planned within 0.5 of {t['reference']} ({t['reference_value']:.1f}) with <= 128 rows: "
                         f"{'met' if w['met'] else 'missed'} (best {w['value']:.1f} at {w['budget']} rows, "
                         f"{w['minus_reference']:+.1f})")
        if t.get("smallest_budget_within"):
            lines.append("    smallest budget within 0.5 of the full-grid PKD ensemble: " + ", ".join(
                f"{p} {b if b is not None else 'none'}" for p, b in t["smallest_budget_within"].items()))
        if "planned_vs_random" in t:
            v = t["planned_vs_random"]
            lines.append(f"    target: planned no worse than random at every budget <= 256: "
                         f"{'met' if v['no_worse_everywhere'] else 'missed'}; interval below 0 at "
                         f"{v['better_with_interval_at'] or 'no budget'}")
        plot_budgets(out / f"pose_efficiency_{k}.png", r, f"{results['arm']}: test split {k}, PKD by recording policy", sec)
    for key, t in results["timing"].items():
        lines.append(f"  time {key:>12}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    return write_table(out, lines)


def run(src: Source, pc: PoseConfig, out: str | Path, argv=None, recompute: bool = False,
        reference: dict | None = None, seconds_per_row: float = SECONDS_PER_ROW) -> dict:
    """The whole study on one source: cells (resumable, ``out/cells``) -> intervals -> report,
    plus the planned rows of the smallest budgets as a CSV (degrees) and a PNG."""
    t0 = time.time()
    prov = provenance(argv, src.inputs)   # taken at the start: the code this run loaded
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pp = prepare(src, pc)
    done, order, planned = cells(pp, out, recompute)
    splits = assemble(pp, done, out, reference)
    results = {"arm": src.name, "kind": src.kind, "splits": splits,
               "targets": {k: targets(v) for k, v in splits.items()},
               "timing": {k: done[k]["timing"] for k in order},
               "stop_epoch": {k: done[k]["stop_epoch"] for k in order},
               "config": {**pp.base, **pc._asdict(), "seconds_per_row": seconds_per_row,
                          "pool_rows": len(_ok_rows(src.grid)), "tests": list(src.tests),
                          "device": str(jax.devices()[0])},
               "cell_commits": cell_commits(done)}
    for b, rec in sorted(planned.items())[:3]:
        if src.kind == "pool":
            idx = np.asarray(rec["index"], np.int64)
            q, u = np.asarray(src.grid.q, np.float64)[idx], np.asarray(src.grid.u, np.float64)[idx]
        else:
            q, u = np.asarray(rec["q"], np.float64), np.asarray(rec["u"], np.float64)
        write_plan(out / f"planned_{b}.csv", q, u, f"{src.name}: the planned policy's {b} rows, in planning order")
        plot_plan(out / f"planned_{b}.png", np.asarray(src.grid.q, np.float64), q, src.limits,
                  f"{src.name}: the planned {b} rows (grey: the grid)")
    results["wall_s"] = round(time.time() - t0, 1)
    results["provenance"] = prov
    report(results, out)
    progress(f"{src.name}: done in {time.time() - t0:.0f} s")
    return results


__all__ = ["BUDGETS", "POLICIES", "PoseConfig", "SECONDS_PER_ROW", "Source", "assemble", "cells", "grid_rows",
           "members_path", "planned_next", "planned_rows", "planned_start", "plot_budgets", "prepare",
           "random_rows", "real_source", "reference_from_results", "run", "targets", "twin_source", "walk_pattern"]
