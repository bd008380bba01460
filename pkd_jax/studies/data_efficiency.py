"""Building blocks of the simulated data-efficiency study (paper Sec. IV-B, Fig. 4).

Data flow, one way: simulated arm (:mod:`pkd_jax.arms.sim`) -> ground-truth sets (one batched MJX
call) -> best least-squares teacher -> perturbed teachers of a stated bias -> padded, stacked
training / validation sets of all seeds x training set sizes -> one vmapped training call
(:func:`pkd_jax.experiment.runner.train_many`).
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.core.train import config_record
from pkd_jax.core.types import Samples
from pkd_jax.experiment.config import RUN_OPTIONS, Opt, check_positive, check_run_fields, require
from pkd_jax.experiment.learners import Learner, Profile, cell_spec, learners, train_grid, uses_teacher
from pkd_jax.experiment.plots import curves, data_efficiency
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.results import column, grid_rows, select_on_valid
from pkd_jax.experiment.runner import describe_timing, stack, take
from pkd_jax.experiment.store import (
    CellStore,
    atomic_write_csv,
    atomic_write_json,
    cell_commits,
    commit_comment,
    provenance,
    run_cells,
    write_table,
)
from pkd_jax.studies.sim_arms import ArmChoice, arm_inputs, setup
from pkd_jax.teacher.bias import avg_rrmse, teacher_of_bias
from pkd_jax.teacher.mlse4pol import identify, psi_mtm, ptm_predict, sample_ptm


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


# --------------------------------------------------------------------- the whole study
DEFAULT_SIZES = (10, 50, 100, 500, 1000, 5000)


class StudyConfig(NamedTuple):
    """One simulated data-efficiency study: the arm and every setting, each default written here
    once (the options of ``sweeps/data_efficiency.py``, :mod:`pkd_jax.experiment.config`)."""

    arm: ArmChoice = ArmChoice()        # the simulated arm (the twin MTM by default)
    seeds: int = 10
    sizes: tuple = DEFAULT_SIZES
    T_p: int = 30000
    max_epochs: int = 2000
    test: int = 20000
    dense: int = 20000
    pool: int | None = None             # samples drawn per seed (None: the largest T^s)
    valid_frac: float = 0.2
    valid_min: int = 10
    low_bias: float = 9.0               # avg RRMSE (%) of the strong teacher
    high_bias: float = 50.0             # ... of the weak teacher
    noise: object = True                # True: the arm's noise levels; None / False: noiseless; or sim.NoiseLevels
    seed: int = 0
    beyond: bool = False                # PKD-val, seed ensembles, the residual student
    chunk: int | None = None            # compaction every `chunk` epochs of one vmapped call (train_many)
    group: object = "auto"              # members in lock-step groups (train_many); None: one vmapped call
    teacher_batch: int = 0              # teacher minibatches of PKD (TrainConfig.teacher_batch); 0: full batch
    choose_tp: tuple = ()               # --beyond: T^p values (< T_p) crossed with the grids, chosen on validation
    learners: tuple = ()                # names of the registry's learners to run (default: all of the study)
    preset: str = "default"             # "quick" from quick(); recorded only

    OPTIONS = {
        "seeds": Opt("seeds (a seed drives data sampling, noise, teacher samples and initialisation)"),
        "sizes": Opt("T^s values", type=int),
        "pool": Opt("samples drawn per seed (default: the largest T^s)", type=int),
        "T_p": Opt("teacher samples T^p", flags=("--teacher-samples",)),
        "max_epochs": Opt("epochs at most"),
        "test": Opt("noiseless test configurations"),
        "dense": Opt("noiseless samples to identify the teacher"),
        "valid_frac": Opt("validation size = max(valid-min, frac * T^s)"),
        "valid_min": Opt("the smallest validation set"),
        "low_bias": Opt("avg RRMSE (%%) of the strong teacher"),
        "high_bias": Opt("avg RRMSE (%%) of the weak teacher"),
        "noise": Opt("noiseless training and validation data", flags=("--no-noise",), negate=True),
        "seed": Opt("master seed"),
        "beyond": Opt("also PKD-val (lambda chosen on validation), seed ensembles and the residual student"),
        "learners": Opt("run only these learners of the registry (pkd_jax.experiment.learners.LEARNERS; default: "
                        "all)", type=str, metavar="NAME"),
        **RUN_OPTIONS,
    }

    @classmethod
    def quick(cls, **kw) -> "StudyConfig":
        """The smoke-run preset: 2 seeds, T^s 10 100 1000, T^p 5000, at most 300 epochs, 2000 test
        and 5000 dense configurations (1000 and 3000 on an MJCF arm, which costs more per row)."""
        mjcf = kw.get("arm", ArmChoice()).is_mjcf()
        return cls(**{**dict(seeds=2, sizes=(10, 100, 1000), T_p=5000, max_epochs=300, test=1000 if mjcf else 2000,
                             dense=3000 if mjcf else 5000, preset="quick"), **kw})

    def validate(self) -> "StudyConfig":
        """The checked config (sizes sorted, ``pool`` resolved, the run options parsed);
        ValueError naming the option."""
        c = check_run_fields(self)._replace(arm=self.arm.validate())
        check_positive(c, "seeds", "T_p", "max_epochs", "test", "dense", "valid_min")
        sizes = tuple(c.sizes)
        require(len(sizes) > 0 and min(sizes) >= 1 and len(set(sizes)) == len(sizes),
                f"--sizes must be distinct positive integers, got {sizes}")
        c = c._replace(sizes=tuple(sorted(sizes)), pool=max(sizes) if c.pool is None else c.pool)
        check_positive(c, "pool")
        require(max(c.sizes) <= c.pool,
                f"T^s = {max(c.sizes)} is larger than the pool of {c.pool} samples per seed (--pool)")
        require(0 <= c.valid_frac <= 10, f"--valid-frac must be in [0, 10], got {c.valid_frac}")
        require(0 < c.low_bias < c.high_bias, f"need 0 < --low-bias < --high-bias, got {c.low_bias}, {c.high_bias}")
        learners(c.beyond, c.learners)   # ValueError naming an unknown learner
        return c


FRESH_TEST_SEED = 20261217
"""The key of the fresh test set (``jax.random.PRNGKey(FRESH_TEST_SEED)``), declared before any
run used it: the test set on which the test-informed rows (the residual student, whose zero
output layer was adopted on the ordinary test set) are reported anew."""


class Study(NamedTuple):
    """Everything a study's cells share: the data, the teachers and the stacked runs."""

    arm: sim.SimArm
    sc: StudyConfig
    psi: object
    label: str
    data: StudySets
    best_joint: np.ndarray      # the best least-squares teacher's RRMSE per joint (fraction)
    teachers: dict              # name -> {"theta", "scale", "rrmse", "target"}
    sys_runs: Samples           # (seeds x sizes, pool, n)
    val_runs: Samples
    run_keys: jax.Array         # initialisation key per run
    seed_keys: jax.Array        # teacher-sample key per run
    setting: dict               # the configuration every cell records
    t_data: float
    fresh: Samples              # the fresh test set (FRESH_TEST_SEED), noiseless


def prepare_study(arm: sim.SimArm, sc: StudyConfig, psi=psi_mtm, label: str = "simulated MTM",
                  config_extra: dict | None = None) -> Study:
    """Ground truth (one MJX call) -> the best least-squares teacher of basis ``psi`` -> a low-
    and a high-bias teacher -> the stacked training and validation sets of all runs."""
    if sc.choose_tp and not sc.beyond:
        raise ValueError("StudyConfig.choose_tp needs beyond=True (T^p is chosen on validation with the grid)")
    sc = sc._replace(noise=sim.NoiseLevels() if sc.noise is True else (sc.noise or None),
                     pool=max(sc.sizes) if sc.pool is None else sc.pool)
    k_data, k_pert, k_runs = jax.random.split(jax.random.PRNGKey(sc.seed), 3)
    nv_max = n_valid(max(sc.sizes), sc.valid_frac, sc.valid_min)
    progress(f"{label}: simulating {sc.seeds} seeds x ({sc.pool} + {nv_max}) noisy samples, {sc.dense} dense and "
             f"{sc.test} test configurations (one MJX call)")
    t0 = time.time()
    data = make_study_sets(arm, k_data, sc.seeds, sc.pool, nv_max, sc.dense, sc.test, sc.noise, n_fresh=sc.test)
    fresh = data.fresh
    t_data = time.time() - t0
    theta_best = identify(data.dense.q, data.dense.u, data.dense.tau, psi=psi)
    best_joint = np.asarray(rrmse(ptm_predict(theta_best, data.test.q, data.test.u, psi), data.test.tau), np.float64)
    progress(f"best LSQ teacher: avg RRMSE {100 * best_joint.mean():.2f} %, per joint "
             + " ".join(f"{100 * x:.1f}" for x in best_joint))
    teachers = {}
    for name, target in (("low_bias", sc.low_bias), ("high_bias", sc.high_bias)):
        # calibrated on the dense (identification) set, never on the test set
        th, scale, got = teacher_of_bias(theta_best, target / 100, data.dense, jax.random.fold_in(k_pert, 0), psi=psi)
        teachers[name] = dict(theta=th, scale=scale, rrmse=got, target=target)
        progress(f"teacher {name}: scale {scale:.4f} -> avg RRMSE {100 * got:.2f} % on the dense set "
                 f"(best LSQ PTM {100 * best_joint.mean():.2f} %)")
    sizes = tuple(sc.sizes)
    sys_runs, val_runs = stack_runs(data.pools, data.valids, sizes, sc.valid_frac, sc.valid_min)
    run_keys = jnp.stack([jax.random.fold_in(jax.random.fold_in(k_runs, s), i)
                          for s in range(sc.seeds) for i in range(len(sizes))])
    seed_keys = jnp.stack([jax.random.fold_in(k_runs, 10_000 + s) for s in range(sc.seeds) for _ in sizes])
    setting = {**(config_extra or {}), "seeds": sc.seeds, "T_s": list(sizes), "T_p": sc.T_p,
            "max_epochs": sc.max_epochs, "test": sc.test, "dense": sc.dense, "pool": sc.pool,
            "valid_frac": sc.valid_frac, "valid_min": sc.valid_min,
            "noise": None if sc.noise is None else sc.noise._asdict(), "seed": sc.seed, "cell_format": 3,
            "fresh_test_seed": FRESH_TEST_SEED}
    return Study(arm, sc, psi, label, data, best_joint, teachers, sys_runs, val_runs, run_keys, seed_keys, setting, t_data,
                 fresh)


class Cell(NamedTuple):
    """One cell of the study: its store key, learner, teacher name (None: no teacher), (cfg,
    hyper, grid) and stored configuration."""

    key: str
    learner: Learner
    teacher: str | None
    spec: tuple
    config: dict


def study_cells(st: Study, prof: Profile = SIM) -> list[Cell]:
    """Every cell: LfS once, every learner that uses a teacher once per teacher."""
    out = []
    for ln in learners(st.sc.beyond, st.sc.learners):
        spec = cell_spec(ln, prof, revolute=(True,) * st.arm.n, max_epochs=st.sc.max_epochs, beyond=st.sc.beyond,
                         T_p=st.sc.T_p, choose_tp=st.sc.choose_tp, teacher_batch=st.sc.teacher_batch)
        for t in (st.teachers if uses_teacher(ln) else [None]):
            cfg, hp, grid = spec
            conf = {**st.setting, "cfg": config_record(cfg), "hyper": hp, "grid": grid, "residual": ln.residual,
                    "teacher": None if t is None else {"target": st.teachers[t]["target"],
                                                       "scale": st.teachers[t]["scale"]}}
            out.append(Cell(ln.name if t is None else f"{ln.name}_{t}", ln, t, spec, conf))
    return out


def pooled_valid(st: Study, j: int) -> Samples:
    """The validation rows of every seed at the j-th T^s, as one set: where the candidates of
    the ``selected`` row (single models and ensembles alike) are scored."""
    n_t = len(st.sc.sizes)
    nv = n_valid(st.sc.sizes[j], st.sc.valid_frac, st.sc.valid_min)
    runs = [take(jax.tree.map(lambda x: x[s * n_t + j], st.val_runs), nv) for s in range(st.sc.seeds)]
    return Samples(*(jnp.concatenate(a) for a in zip(*runs)))


ROW_KEYS = ("base", "val", "base_ens", "val_ens", "val2_ens")


def train_cell(st: Study, ln: Learner, teacher: str | None, spec: tuple, out: Path, name: str) -> dict:
    """Seeds x sizes x grid settings of one learner in ONE vmapped call (:func:`train_grid`);
    per size, the rows of :func:`pkd_jax.experiment.results.grid_rows` over the seeds on the test set and
    (``valid_rows``, their avg RRMSE) on the pooled validation set (:func:`pooled_valid`)."""
    cfg, hp0, grid = spec
    seeds, sizes, test = st.sc.seeds, tuple(st.sc.sizes), st.data.test
    theta = None if teacher is None else st.teachers[teacher]["theta"]
    ptm = None
    if theta is not None:
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, st.sc.T_p, st.arm.limits, st.psi))(st.seed_keys)
    pooled = {f"valid_{t}": pooled_valid(st, j) for j, t in enumerate(sizes)}
    err, verr, pred, res, t = train_grid(cfg, hp0, grid, st.run_keys, st.sys_runs, st.val_runs,
                                         {"test": test, "fresh": st.fresh, **pooled}, cfg.revolute, ptm,
                                         theta if ln.residual else None, st.psi, chunk=st.sc.chunk,
                                         group=st.sc.group)
    n_t, n_g = len(sizes), len(grid)
    verr = verr.reshape(seeds, n_t, n_g)
    by_size = lambda a: a.reshape(seeds, n_t, n_g, *a.shape[2:])
    per_size = [grid_rows(by_size(err["test"])[:, j], verr[:, j], by_size(pred["test"])[:, j], test) for j in range(n_t)]
    rows = {k: [r[k] for r in per_size] for k in ROW_KEYS if k in per_size[0]}
    per_fresh = [grid_rows(by_size(err["fresh"])[:, j], verr[:, j], by_size(pred["fresh"])[:, j], st.fresh)
                 for j in range(n_t)]
    fresh_rows = {k: [r[k] for r in per_fresh] for k in rows}
    v_rows = [grid_rows(by_size(err[k])[:, j], verr[:, j], by_size(pred[k])[:, j], pooled[k])
              for j, k in enumerate(pooled)]
    valid_rows = {k: [r[k]["avg_mean"] for r in v_rows] for k in rows}
    err = by_size(err["test"])
    tc, vc = np.asarray(res.train_curve), np.asarray(res.valid_curve)
    step = n_t * n_g
    for j in sorted({0, n_t - 1}):   # learning curves of the smallest and the largest T^s, all seeds
        curves(tc[j * n_g::step], vc[j * n_g::step], f"{st.label}, {name}, T^s = {sizes[j]} (all seeds)",
               out / f"curves_{name}_Ts{sizes[j]}.png")
    progress(f"{name}: {describe_timing(t)}; avg RRMSE % "
             + ", ".join(f"{s}: {r['avg_mean']:.1f}" for s, r in zip(sizes, rows["base"])))
    return {"rows": rows, "fresh_rows": fresh_rows, "valid_rows": valid_rows,
            "choice": np.stack([r["choice"] for r in per_size], 1).tolist(),
            "rrmse_runs": (100 * err).round(3).tolist(), "valid_rrmse_runs": (100 * verr).round(3).tolist(),
            "timing": t, "stop_epoch": np.asarray(res.stop_epoch).reshape(seeds, n_t, n_g).tolist()}


def _selected(rows: dict, valid: dict, n_sizes: int, fenced: dict) -> tuple[dict, dict]:
    """The ``selected`` column: per T^s the candidate (every row, the PTM and the ensembles
    included, less the test-informed rows ``fenced``) with the lowest avg RRMSE on the pooled
    validation set; its test numbers, name and validation score
    (:func:`pkd_jax.experiment.results.select_on_valid`)."""
    cand = {m: v for m, v in valid.items() if m not in fenced}
    picks = [select_on_valid({m: v[j] for m, v in cand.items()}) for j in range(n_sizes)]
    col = {f: [rows[m][f][j] for j, (m, _) in enumerate(picks)] for f in rows["PTM"]}
    return col, {"rule": "lowest avg RRMSE on the validation rows of all seeds at that T^s (the rows that also "
                         "early-stopped every run), test-informed rows excluded",
                 "candidates": list(cand), "fenced": dict(fenced), "chosen": [m for m, _ in picks],
                 "valid_avg_rrmse": [round(v, 3) for _, v in picks],
                 "valid_scores": {m: [round(x, 3) for x in v] for m, v in valid.items()}}


def assemble(st: Study, cells: list, done: dict, prof: Profile = SIM) -> dict:
    """The results dict of a study from its finished cells: per teacher the PTM row and every
    learner's rows (named by the registry), choices and grids; config and timing."""
    sizes, n_j = list(st.sc.sizes), st.arm.n
    test = st.data.test
    res_t = {}
    for tname, tinfo in st.teachers.items():
        ptm_err = 100 * np.asarray(rrmse(ptm_predict(tinfo["theta"], test.q, test.u, st.psi), test.tau), np.float64)
        ptm_row = {"per_joint_mean": ptm_err.round(3).tolist(), "per_joint_std": [0.0] * n_j,
                   "avg_mean": round(float(ptm_err.mean()), 3), "avg_std": 0.0}
        rows, extra, fresh, fenced = {"PTM": column([ptm_row] * len(sizes))}, {}, {}, {}
        valid = {"PTM": [100 * avg_rrmse(tinfo["theta"], pooled_valid(st, j), st.psi) for j in range(len(sizes))]}
        for key, ln, t, (_, _, grid), _ in cells:
            if t not in (None, tname):
                continue
            for k, row in ln.row_names(st.sc.beyond).items():
                rows[row] = column(done[key]["rows"][k])
                fresh[row] = column(done[key]["fresh_rows"][k])
                valid[row] = done[key]["valid_rows"][k]
                if ln.test_informed:
                    fenced[row] = ln.test_informed
            if len(grid) > 1:
                extra[f"{ln.name}_choice"], extra[f"{ln.name}_grid"] = done[key]["choice"], grid
        rows["selected"], extra["selection"] = _selected(rows, valid, len(sizes), fenced)
        ptm_fresh = 100 * np.asarray(rrmse(ptm_predict(tinfo["theta"], st.fresh.q, st.fresh.u, st.psi), st.fresh.tau),
                                     np.float64)
        fresh["PTM"] = column([{"per_joint_mean": ptm_fresh.round(3).tolist(), "per_joint_std": [0.0] * n_j,
                                "avg_mean": round(float(ptm_fresh.mean()), 3), "avg_std": 0.0}] * len(sizes))
        fresh["selected"] = {f: [fresh[m][f][j] for j, m in enumerate(extra["selection"]["chosen"])]
                             for f in fresh["PTM"]}
        extra["fresh_test"] = {"seed": FRESH_TEST_SEED, "rows": fresh,
                               "test_informed": {m: {"test_informed": True, "reason": why} for m, why in fenced.items()}}
        res_t[tname] = {"T_s": sizes, **rows, **extra,
                        "teacher": {"perturbation": "theta * (1 + scale * z), z ~ N(0, 1) fixed",
                                    "scale": tinfo["scale"], "target_avg_rrmse": tinfo["target"],
                                    "calibrated_on": "dense", "dense_avg_rrmse": round(100 * tinfo["rrmse"], 3)}}
    config = {**st.setting, **{ln: {"cfg": prof.cfg[ln]._replace(revolute=(True,) * n_j)._asdict(), "hyper": prof.hp[ln]}
                            for ln in prof.cfg},
              "grids": {k: v for k, v in prof.grid.items()}, "beyond": st.sc.beyond, "chunk": st.sc.chunk, "group": st.sc.group,
              "quick": st.sc.preset == "quick", "device": str(jax.devices()[0])}
    return {"teachers": res_t, "timing": {k: done[k]["timing"] for k in done} | {"data_s": st.t_data},
            "best_ptm_avg_rrmse": round(100 * float(st.best_joint.mean()), 3),
            "best_ptm_per_joint": (100 * st.best_joint).round(3).tolist(), "config": config}


def report(results: dict, out: Path, label: str, seeds: int) -> list[str]:
    """results.json, results.csv (the commit in its first line), one PNG per teacher and the
    table (printed and saved as table.txt)."""
    atomic_write_json(out / "results.json", results)
    any_t = next(iter(results["teachers"].values()))
    sizes, n_j = any_t["T_s"], len(any_t["PTM"]["per_joint_mean"][0])
    csv_rows = [["teacher", "method", "T_s", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(n_j)]]
    lines = []
    for tname, tr in results["teachers"].items():
        rows = {m: r for m, r in tr.items() if isinstance(r, dict) and "avg_mean" in r}
        for m, r in rows.items():
            for j, s in enumerate(sizes):
                csv_rows.append([tname, m, s, r["avg_mean"][j], r["avg_std"][j], *r["per_joint_mean"][j]])
        ptm = rows["PTM"]["avg_mean"][0]
        data_efficiency(sizes, {m: r for m, r in rows.items() if m != "PTM"},
                        f"{label}, {tname.replace('_', '-')} teacher ({seeds} seeds)",
                        out / f"data_efficiency_{tname}.png", lines={f"PTM ({ptm:.1f} %)": ptm})
        lines.append(f"{label}, {tname} teacher (PTM {ptm:.1f} %): avg RRMSE %, mean +- std over {seeds} seeds")
        lines.append("  " + "T^s".rjust(18) + "".join(f"{s:>14}" for s in sizes))
        for m in [m for m in rows if m != "PTM"]:
            lines.append("  " + m.rjust(18) + "".join(f"{mu:8.1f} +-{sd:4.1f}"
                                                      for mu, sd in zip(rows[m]["avg_mean"], rows[m]["avg_std"])))
        if "selection" in tr:
            lines.append("  " + "selected is".rjust(18) + "".join(f"{m[:13]:>14}" for m in tr["selection"]["chosen"]))
        ft = tr.get("fresh_test", {})
        if ft.get("test_informed"):
            lines.append(f"  fresh test set (seed {ft['seed']}), the test-informed rows beside PTM / PKD / selected:")
            for m in ["PTM", "PKD", "selected", *ft["test_informed"]]:
                if m in ft["rows"]:
                    r = ft["rows"][m]
                    lines.append("  " + m.rjust(18) + "".join(f"{mu:8.1f} +-{sd:4.1f}"
                                                              for mu, sd in zip(r["avg_mean"], r["avg_std"])))
    atomic_write_csv(out / "results.csv", csv_rows, commit_comment(results.get("provenance", {})))
    for m, t in results["timing"].items():
        if isinstance(t, dict):
            lines.append(f"  time {m:>14}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['runs']} runs)")
    tm = results["timing"]
    lines.append(f"  wall {tm['wall_s']:.0f} s (data {tm['data_s']:.1f} s) on {results['config']['device']}")
    return write_table(out, lines).split("\n")


def run_study(arm: sim.SimArm, sc: StudyConfig, out: str | Path, *, psi=psi_mtm, label: str = "simulated MTM",
              config_extra: dict | None = None, results_extra: dict | None = None, prof: Profile = SIM,
              recompute: bool = False, argv=None) -> dict:
    """The simulated data-efficiency study on ``arm`` (all joints revolute), resumable:
    :func:`prepare_study` -> every cell of :func:`study_cells` (one vmapped call each, kept in
    ``out/cells``) -> :func:`assemble` -> :func:`report` (``out/results.json``, ``results.csv``,
    ``table.txt``, ``data_efficiency_<teacher>.png``, learning curves). ``config_extra`` joins
    the cells' configuration (a change recomputes them) and the results' config;
    ``results_extra`` joins the results. ``sc`` is validated here. Returns the results dict."""
    t_start = time.time()
    sc = sc.validate()
    out = Path(out)
    st = prepare_study(arm, sc, psi, label, config_extra)
    cells = study_cells(st, prof)
    by_key = {c.key: c for c in cells}
    g = lambda k: len(by_key[k].spec[2])
    inputs = arm_inputs(arm)
    done = run_cells(CellStore(out, inputs), [(c.key, c.config) for c in cells],
                     lambda k: train_cell(st, by_key[k].learner, by_key[k].teacher, by_key[k].spec, out, k),
                     lambda k: f"{sc.seeds} seeds x {len(sc.sizes)} sizes x {g(k)} settings = "
                               f"{sc.seeds * len(sc.sizes) * g(k)} trainings in one jitted call",
                     recompute=recompute)
    results = assemble(st, cells, done, prof)
    results["cell_commits"] = cell_commits(done)
    results["timing"]["wall_s"] = time.time() - t_start
    results.update(results_extra or {})
    results["provenance"] = provenance(argv, inputs)
    report(results, out, label, sc.seeds)
    return results


def run(cfg: StudyConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The study of a Config (validated here): its arm (:func:`pkd_jax.studies.sim_arms.setup`,
    the arm's noise levels unless ``cfg.noise`` says otherwise), then :func:`run_study`.
    ``run(StudyConfig.quick(), "results/sim_quick")``. Returns the results dict."""
    cfg = cfg.validate()
    su = setup(cfg.arm._replace(seed=cfg.seed))
    sc = cfg._replace(noise=su.noise if cfg.noise is True else cfg.noise)
    return run_study(su.arm, sc, out, psi=su.psi, label=su.label, config_extra=su.config_extra or None,
                     results_extra=su.results_extra or None, recompute=recompute, argv=argv)
