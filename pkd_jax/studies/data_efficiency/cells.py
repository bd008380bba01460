"""The data-efficiency study prepared and its cells: ground truth -> the best least-squares teacher ->
a low- and a high-bias teacher -> the stacked runs (:class:`Study`), then one cell per learner and
teacher, each ONE vmapped training call over seeds x sizes x grid settings."""
from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.train import config_record
from pkd_jax.core.types import Samples
from pkd_jax.experiment.learners import Learner, Profile, cell_spec, learners, train_grid, uses_teacher
from pkd_jax.experiment.plots import curves
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.results import grid_rows
from pkd_jax.experiment.runner import describe_timing, take
from pkd_jax.studies.data_efficiency.config import FRESH_TEST_SEED, StudyConfig
from pkd_jax.studies.data_efficiency.sets import StudySets, make_study_sets, n_valid, stack_runs
from pkd_jax.teacher.bias import teacher_of_bias
from pkd_jax.teacher.mlse4pol import identify, psi_mtm, ptm_predict, sample_ptm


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
