"""Building blocks of the simulated data-efficiency study (paper Sec. IV-B, Fig. 4).

Data flow, one way: simulated arm (:mod:`pkd_jax.sim`) -> ground-truth sets (one batched MJX
call) -> best least-squares teacher -> perturbed teachers of a stated bias -> padded, stacked
training / validation sets of all seeds x training set sizes -> one vmapped training call
(:func:`pkd_jax.sweep.train_many`).
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax import sim
from pkd_jax.metrics import rrmse
from pkd_jax.sampling import sample_q, sample_u
from pkd_jax.plots import curves, data_efficiency
from pkd_jax.sweep import (CellStore, atomic_write_csv, atomic_write_json, grid_rows, progress, stack, take,
                           train_grid, with_teacher_sizes, write_table)
from pkd_jax.teacher import PTMParams, identify, psi_mtm, ptm_predict, sample_ptm
from pkd_jax.train import TrainConfig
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


# --------------------------------------------------------------------- the whole study
LFS = dict(cfg=TrainConfig(method="lfs"), hp=dict(lr=0.06, weight_decay=1e-4))
"""LfS settings of the simulated study (and of the simulated drift test)."""
PKD = dict(cfg=TrainConfig(method="pkd", mix="convex"),
           hp=dict(lr=0.01, weight_decay=1e-4, lam0=1.0, lam1=0.5, lam_steps=100.0))
"""PKD settings: convex loss (eq. 24), lambda from 1 to 0.5 over 100 epochs."""
PKD_PAPER = dict(lam0=1.0, lam1=0.5, lam_steps=100.0)
"""The paper's PKD schedule: the baseline row "PKD", entry 0 of every grid."""
GRID = [dict(lam0=1.0, lam1=0.8, lam_steps=100.0), dict(lam0=1.0, lam1=0.2, lam_steps=100.0),
        dict(lam0=1.0, lam1=0.05, lam_steps=200.0), dict(lam0=0.9, lam1=0.0, lam_steps=300.0)]
"""Beyond the paper (--beyond): lambda schedules trained in the same vmapped call and chosen per
seed and T^s on the validation set ("PKD-val"; the additive form L_sys + l L_ptm is the convex
one with l' = l / (1 + l) and the loss scaled, which Adam nearly ignores)."""


RESIDUAL = dict(cfg=PKD["cfg"]._replace(zero_output_layer=True, stop_after_ramp=True), hp=PKD["hp"])
"""The residual student tau_hat = PTM + net (--beyond): PKD's settings and grid, output layers that
start at 0 (the student starts as its teacher) and no early stop before the lambda ramp ends.
With lambda near 1 the first epochs pull the correction towards 0, so the validation loss first
gets worse: with the plain patience of 30, 22-31 % of the simulated residual runs stopped at
epoch 30 and kept their initial nets (3-seed quick run: 10 of 15 runs at T^s = 1000, avg RRMSE
8.6 % = the teacher's; waiting for the ramp: 2.2-2.4 %, see docs/beyond.md)."""
RESIDUAL_GRID = [PKD_PAPER] + GRID
"""The residual student's lambda schedules, chosen per seed and T^s on validation."""


class StudyConfig(NamedTuple):
    """One simulated data-efficiency study (the options of ``sweeps/data_efficiency.py``)."""

    seeds: int = 10
    sizes: tuple = (10, 50, 100, 500, 1000, 5000)
    T_p: int = 30000
    max_epochs: int = 2000
    test: int = 20000
    dense: int = 20000
    pool: int = 5000
    valid_frac: float = 0.2
    valid_min: int = 10
    low_bias: float = 9.0               # avg RRMSE (%) of the strong teacher
    high_bias: float = 50.0             # ... of the weak teacher
    noise: object = sim.NoiseLevels()   # None: noiseless training and validation data
    seed: int = 0
    beyond: bool = False                # PKD-val, seed ensembles, the residual student
    chunk: int | None = 50              # compaction every `chunk` epochs (train_many); None: one call
    choose_tp: tuple = ()               # --beyond: T^p values (< T_p) crossed with the grids, chosen on validation
    quick: bool = False                 # recorded only


def _column(rows: Sequence[dict]) -> dict:
    return {"avg_mean": [r["avg_mean"] for r in rows], "avg_std": [r["avg_std"] for r in rows],
            "per_joint_mean": [r["per_joint_mean"] for r in rows], "per_joint_std": [r["per_joint_std"] for r in rows]}


def _train_cell(cfg, hp0: dict, grid: list[dict], theta, residual: bool, ctx: dict, out: Path, name: str) -> dict:
    """Seeds x sizes x grid settings in ONE vmapped call (:func:`pkd_jax.sweep.train_grid`);
    per size, the rows of :func:`pkd_jax.sweep.grid_rows` over the seeds."""
    seeds, sizes, test, psi, label = ctx["seeds"], ctx["sizes"], ctx["test"], ctx["psi"], ctx["label"]
    ptm = None
    if theta is not None:
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, ctx["T_p"], ctx["limits"], psi))(ctx["seed_keys"])
    err, verr, pred, res, t = train_grid(cfg, hp0, grid, ctx["run_keys"], ctx["sys_runs"], ctx["val_runs"],
                                         {"test": test}, cfg.revolute, ptm, theta if residual else None, psi,
                                         chunk=ctx["chunk"])
    err, pred = err["test"], pred["test"]
    n_t, n_g = len(sizes), len(grid)
    err, verr = err.reshape(seeds, n_t, n_g, -1), verr.reshape(seeds, n_t, n_g)
    pred = pred.reshape(seeds, n_t, n_g, *pred.shape[2:])
    per_size = [grid_rows(err[:, j], verr[:, j], pred[:, j], test) for j in range(n_t)]
    rows = {k: [r[k] for r in per_size] for k in ("base", "val", "base_ens", "val_ens")}
    tc, vc = np.asarray(res.train_curve), np.asarray(res.valid_curve)
    step = n_t * n_g
    for j in sorted({0, n_t - 1}):   # learning curves of the smallest and the largest T^s, all seeds
        curves(tc[j * n_g::step], vc[j * n_g::step], f"{label}, {name}, T^s = {sizes[j]} (all seeds)",
               out / f"curves_{name}_Ts{sizes[j]}.png")
    return {"rows": rows, "choice": np.stack([r["choice"] for r in per_size], 1).tolist(),
            "rrmse_runs": (100 * err).round(3).tolist(), "valid_rrmse_runs": (100 * verr).round(3).tolist(),
            "timing": t, "stop_epoch": np.asarray(res.stop_epoch).reshape(seeds, n_t, n_g).tolist()}


def run_study(arm: sim.SimArm, sc: StudyConfig, out: str | Path, *, psi=psi_mtm, label: str = "simulated MTM",
              config_extra: dict | None = None, results_extra: dict | None = None) -> dict:
    """The simulated data-efficiency study on ``arm`` (all joints revolute), resumable.

    Ground truth (one MJX call) -> the best least-squares teacher of basis ``psi`` -> a low- and
    a high-bias teacher -> LfS once and PKD per teacher (with ``sc.beyond`` also the lambda grid,
    seed ensembles and the residual student), each one vmapped call over seeds x sizes (x grid),
    kept as a cell in ``out/cells`` -> ``out/results.json``, ``results.csv``, ``table.txt``,
    ``data_efficiency_<teacher>.png``, learning curves. ``config_extra`` joins the cells'
    configuration (a change recomputes them) and the results' config; ``results_extra`` joins
    the results. Returns the results dict.
    """
    t_start = time.time()
    out = Path(out)
    store = CellStore(out)
    n_j = arm.n
    revolute = (True,) * n_j
    key = jax.random.PRNGKey(sc.seed)
    k_data, k_pert, k_runs = jax.random.split(key, 3)
    nv_max = n_valid(max(sc.sizes), sc.valid_frac, sc.valid_min)
    progress(f"{label}: simulating {sc.seeds} seeds x ({sc.pool} + {nv_max}) noisy samples, {sc.dense} dense and "
             f"{sc.test} test configurations (one MJX call)")
    t0 = time.time()
    data = make_study_sets(arm, k_data, sc.seeds, sc.pool, nv_max, sc.dense, sc.test, sc.noise)
    t_data = time.time() - t0

    test_err = jax.jit(lambda th: rrmse(ptm_predict(th, data.test.q, data.test.u, psi), data.test.tau, data.test.mask))
    theta_best = identify(data.dense.q, data.dense.u, data.dense.tau, psi=psi)
    best_joint = np.asarray(test_err(theta_best), np.float64)
    best = float(best_joint.mean())
    progress(f"best LSQ teacher: avg RRMSE {100 * best:.2f} %, per joint " + " ".join(f"{100 * x:.1f}" for x in best_joint))
    teachers = {}
    for name, target in (("low_bias", sc.low_bias), ("high_bias", sc.high_bias)):
        th, scale, got = teacher_of_bias(theta_best, target / 100, data.test, jax.random.fold_in(k_pert, 0), psi=psi)
        teachers[name] = dict(theta=th, scale=scale, rrmse=got, target=target)
        progress(f"teacher {name}: scale {scale:.4f} -> avg RRMSE {100 * got:.2f} % (best LSQ PTM {100 * best:.2f} %)")

    seeds, sizes = sc.seeds, tuple(sc.sizes)
    sys_runs, val_runs = stack_runs(data.pools, data.valids, sizes, sc.valid_frac, sc.valid_min)
    run_keys = jnp.stack([jax.random.fold_in(jax.random.fold_in(k_runs, s), i)
                          for s in range(seeds) for i in range(len(sizes))])
    seed_keys = jnp.stack([jax.random.fold_in(k_runs, 10_000 + s) for s in range(seeds) for _ in sizes])

    base = {**(config_extra or {}), "seeds": seeds, "T_s": list(sizes), "T_p": sc.T_p, "max_epochs": sc.max_epochs,
            "test": sc.test, "dense": sc.dense, "pool": sc.pool, "valid_frac": sc.valid_frac,
            "valid_min": sc.valid_min, "noise": None if sc.noise is None else sc.noise._asdict(), "seed": sc.seed}
    if sc.choose_tp and not sc.beyond:
        raise ValueError("StudyConfig.choose_tp needs beyond=True (T^p is chosen on validation with the grid)")
    grid = with_teacher_sizes([PKD_PAPER] + (GRID if sc.beyond else []), sc.choose_tp, sc.T_p)
    resid_grid = with_teacher_sizes(RESIDUAL_GRID, sc.choose_tp, sc.T_p)
    lfs = dict(cfg=LFS["cfg"]._replace(revolute=revolute), hp=LFS["hp"])
    pkd = dict(cfg=PKD["cfg"]._replace(revolute=revolute), hp=PKD["hp"])
    resid = dict(cfg=RESIDUAL["cfg"]._replace(revolute=revolute), hp=RESIDUAL["hp"])
    cells = [("LfS", None, lfs, [{}], False)]
    cells += [(f"PKD_{t}", t, pkd, grid, False) for t in teachers]
    if sc.beyond:
        cells += [(f"residual_{t}", t, resid, resid_grid, True) for t in teachers]
    ctx = dict(seeds=seeds, sizes=sizes, run_keys=run_keys, seed_keys=seed_keys, sys_runs=sys_runs, val_runs=val_runs,
               test=data.test, T_p=sc.T_p, limits=arm.limits, psi=psi, label=label, chunk=sc.chunk)
    timing, rows_of = {}, {}
    for i, (name, teacher, spec, g, residual) in enumerate(cells):
        cfg = spec["cfg"]._replace(max_epochs=sc.max_epochs)
        conf = {**base, "cfg": cfg._asdict(), "hyper": spec["hp"], "grid": g, "residual": residual,
                "teacher": None if teacher is None else {"target": teachers[teacher]["target"],
                                                         "scale": teachers[teacher]["scale"]}}
        cell = store.get(name, conf)
        if cell is None:
            progress(f"[{i + 1}/{len(cells)}] {name}: {seeds} seeds x {len(sizes)} sizes x {len(g)} settings = "
                     f"{seeds * len(sizes) * len(g)} trainings in one vmapped call")
            th = None if teacher is None else teachers[teacher]["theta"]
            cell = _train_cell(cfg, spec["hp"], g, th, residual, ctx, out, name)
            store.put(name, cell, conf)
            t = cell["timing"]
            progress(f"{name}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s; avg RRMSE % "
                     + ", ".join(f"{s}: {r['avg_mean']:.1f}" for s, r in zip(sizes, cell["rows"]["base"])))
        else:
            progress(f"[{i + 1}/{len(cells)}] {name}: finished earlier, reusing {store._path(name)}")
        timing[name] = cell["timing"]
        rows_of[name] = {**cell["rows"], "choice": cell["choice"]}

    res_t, lines = {}, []
    csv_rows = [["teacher", "method", "T_s", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(n_j)]]
    for tname, tinfo in teachers.items():
        ptm_err = 100 * np.asarray(test_err(tinfo["theta"]), np.float64)
        ptm_row = {"per_joint_mean": ptm_err.round(3).tolist(), "per_joint_std": [0.0] * n_j,
                   "avg_mean": round(float(ptm_err.mean()), 3), "avg_std": 0.0}
        rows = {"PTM": _column([ptm_row] * len(sizes)), "LfS": _column(rows_of["LfS"]["base"]),
                "PKD": _column(rows_of[f"PKD_{tname}"]["base"])}
        extra = {}
        if sc.beyond:
            rows["LfS-ensemble"] = _column(rows_of["LfS"]["base_ens"])
            rows["PKD-val"] = _column(rows_of[f"PKD_{tname}"]["val"])
            rows["ensemble"] = _column(rows_of[f"PKD_{tname}"]["val_ens"])
            rows["residual"] = _column(rows_of[f"residual_{tname}"]["val"])
            rows["residual-ensemble"] = _column(rows_of[f"residual_{tname}"]["val_ens"])
            extra = {"PKD-val_choice": rows_of[f"PKD_{tname}"]["choice"],
                     "residual_choice": rows_of[f"residual_{tname}"]["choice"], "grid": grid,
                     "residual_grid": resid_grid}
        res_t[tname] = {"T_s": list(sizes), **rows, **extra,
                        "teacher": {"perturbation": "theta * (1 + scale * z), z ~ N(0, 1) fixed",
                                    "scale": tinfo["scale"], "target_avg_rrmse": tinfo["target"],
                                    "avg_rrmse": round(100 * tinfo["rrmse"], 3)}}
        for m in rows:
            for j, s in enumerate(sizes):
                csv_rows.append([tname, m, s, rows[m]["avg_mean"][j], rows[m]["avg_std"][j], *rows[m]["per_joint_mean"][j]])
        data_efficiency(sizes, {m: r for m, r in rows.items() if m != "PTM"},
                        f"{label}, {tname.replace('_', '-')} teacher ({seeds} seeds)",
                        out / f"data_efficiency_{tname}.png", lines={f"PTM ({ptm_row['avg_mean']:.1f} %)": ptm_row["avg_mean"]})
        lines.append(f"{label}, {tname} teacher (PTM {ptm_row['avg_mean']:.1f} %): avg RRMSE %, mean +- std over "
                     f"{seeds} seeds")
        lines.append("  " + "T^s".rjust(18) + "".join(f"{s:>14}" for s in sizes))
        for m in [m for m in rows if m != "PTM"]:
            lines.append("  " + m.rjust(18) + "".join(f"{mu:8.1f} +-{sd:4.1f}"
                                                      for mu, sd in zip(rows[m]["avg_mean"], rows[m]["avg_std"])))

    wall = time.time() - t_start
    results = {"teachers": res_t, "timing": {**timing, "data_s": t_data, "wall_s": wall},
               "best_ptm_avg_rrmse": round(100 * best, 3), "best_ptm_per_joint": (100 * best_joint).round(3).tolist(),
               **(results_extra or {}),
               "config": {**base, "LfS": {"cfg": lfs["cfg"]._asdict(), "hyper": LFS["hp"]},
                          "PKD": {"cfg": pkd["cfg"]._asdict(), "hyper": {**PKD["hp"], **PKD_PAPER}},
                          "beyond_grid": grid if sc.beyond else None, "chunk": sc.chunk,
                          "device": str(jax.devices()[0]), "quick": sc.quick}}
    atomic_write_json(out / "results.json", results)
    atomic_write_csv(out / "results.csv", csv_rows)
    for m, t in timing.items():
        lines.append(f"  time {m:>14}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['runs']} runs)")
    lines.append(f"  wall {wall:.0f} s (data {t_data:.1f} s) on {jax.devices()[0]}")
    write_table(out, lines)
    return results
