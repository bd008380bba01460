"""The simulated data-efficiency study (paper Sec. IV-B, Fig. 4): PTM vs LfS vs PKD.

    python sweeps/data_efficiency.py --out results/sim [--quick]

On the built-in simulated MTM (``pkd_jax/robots/mtm.xml``; ground truth from MJX, with a
cable/spring disturbance that couples joints and a friction-like direction-dependent part):

1. the best analytical teacher: the MLSE4POL PTM identified by least squares on dense
   noiseless ground truth; its error is the structural error of the physical model;
2. a low-bias and a high-bias teacher: that PTM with every parameter scaled by (1 + s z),
   z ~ N(0, 1) fixed, s found by bisection so that the teacher's avg RRMSE on the test set is
   ``--low-bias`` / ``--high-bias`` (paper: about 9 % and 50 %);
3. for T^s in ``--sizes`` and ``--seeds`` seeds (a seed drives data sampling, noise, teacher
   samples and initialisation), LfS once and PKD per teacher; all seeds x T^s of one method
   and teacher are ONE jitted vmapped call (D_sys padded to the largest T^s with masks);
4. RRMSE on a noiseless test set; ``OUT/results.json``, ``OUT/results.csv``, one PNG per
   teacher (``OUT/data_efficiency_<teacher>.png``), learning curves.

Finished cells (one vmapped call each) are kept in ``OUT/cells/``; a rerun skips them.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax import sim
from pkd_jax.metrics import rrmse
from pkd_jax.plots import curves, data_efficiency
from pkd_jax.simstudy import avg_rrmse, make_study_sets, n_valid, stack_runs, teacher_of_bias
from pkd_jax.sweep import (CellStore, atomic_write_csv, atomic_write_json, grid_rows, progress, train_grid,
                           write_table)
from pkd_jax.teacher import identify, ptm_predict, sample_ptm
from pkd_jax.train import TrainConfig

REVOLUTE = (True,) * 6
DEFAULT_SIZES = (10, 50, 100, 500, 1000, 5000)
QUICK = dict(seeds=2, sizes=(10, 100, 1000), teacher_samples=5000, max_epochs=300, test=2000, dense=5000)

LFS = dict(cfg=TrainConfig(method="lfs"), hp=dict(lr=0.06, weight_decay=1e-4))
PKD = dict(cfg=TrainConfig(method="pkd", mix="convex"),
           hp=dict(lr=0.01, weight_decay=1e-4, lam0=1.0, lam1=0.5, lam_steps=100.0))
PKD_PAPER = dict(lam0=1.0, lam1=0.5, lam_steps=100.0)
"""The paper's PKD schedule: the baseline row "PKD", entry 0 of every grid."""
GRID = [dict(lam0=1.0, lam1=0.8, lam_steps=100.0), dict(lam0=1.0, lam1=0.2, lam_steps=100.0),
        dict(lam0=1.0, lam1=0.05, lam_steps=200.0), dict(lam0=0.9, lam1=0.0, lam_steps=300.0)]
"""Beyond the paper (--beyond): lambda schedules trained in the same vmapped call and chosen per
seed and T^s on the validation set ("PKD-val"; the additive form L_sys + l L_ptm is the convex
one with l' = l / (1 + l) and the loss scaled, which Adam nearly ignores)."""


def parse(argv, quick: dict = QUICK, description: str = __doc__):
    """The study's command line (shared with sweeps/other_arm.py, which passes its own --quick sizes)."""
    QUICK = quick  # noqa: N806
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--quick", action="store_true",
                    help=f"smoke run: {QUICK['seeds']} seeds, T^s {QUICK['sizes']}, T^p {QUICK['teacher_samples']}, "
                         f"{QUICK['max_epochs']} epochs at most")
    ap.add_argument("--seeds", type=int, default=None, help="seeds (default 10)")
    ap.add_argument("--sizes", type=int, nargs="+", default=None, help=f"T^s values (default {DEFAULT_SIZES})")
    ap.add_argument("--pool", type=int, default=None, help="samples drawn per seed (default: the largest T^s)")
    ap.add_argument("--teacher-samples", type=int, default=None, help="T^p (default 30000)")
    ap.add_argument("--max-epochs", type=int, default=None, help="default 2000")
    ap.add_argument("--test", type=int, default=None, help="noiseless test configurations (default 20000)")
    ap.add_argument("--dense", type=int, default=None, help="noiseless samples to identify the teacher (default 20000)")
    ap.add_argument("--valid-frac", type=float, default=0.2, help="validation size = max(valid-min, frac * T^s)")
    ap.add_argument("--valid-min", type=int, default=10)
    ap.add_argument("--low-bias", type=float, default=9.0, help="avg RRMSE (%%) of the strong teacher")
    ap.add_argument("--high-bias", type=float, default=50.0, help="avg RRMSE (%%) of the weak teacher")
    ap.add_argument("--no-noise", action="store_true", help="noiseless training and validation data")
    ap.add_argument("--seed", type=int, default=0, help="master seed")
    ap.add_argument("--beyond", action="store_true",
                    help="also PKD-val (lambda chosen on validation), seed ensembles and the residual student")
    a = ap.parse_args(argv)
    q = a.quick
    a.seeds = a.seeds if a.seeds is not None else (QUICK["seeds"] if q else 10)
    a.sizes = tuple(a.sizes) if a.sizes is not None else (QUICK["sizes"] if q else DEFAULT_SIZES)
    a.teacher_samples = a.teacher_samples if a.teacher_samples is not None else (QUICK["teacher_samples"] if q else 30000)
    a.max_epochs = a.max_epochs if a.max_epochs is not None else (QUICK["max_epochs"] if q else 2000)
    a.test = a.test if a.test is not None else (QUICK["test"] if q else 20000)
    a.dense = a.dense if a.dense is not None else (QUICK["dense"] if q else 20000)
    a.pool = a.pool if a.pool is not None else max(a.sizes)
    for name in ("seeds", "teacher_samples", "max_epochs", "test", "dense", "valid_min", "pool"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if min(a.sizes) < 1 or len(set(a.sizes)) != len(a.sizes):
        ap.error(f"--sizes must be distinct positive integers, got {a.sizes}")
    a.sizes = tuple(sorted(a.sizes))
    if max(a.sizes) > a.pool:
        ap.error(f"T^s = {max(a.sizes)} is larger than the pool of {a.pool} samples per seed (--pool)")
    if not 0 <= a.valid_frac <= 10:
        ap.error(f"--valid-frac must be in [0, 10], got {a.valid_frac}")
    if not 0 < a.low_bias < a.high_bias:
        ap.error(f"need 0 < --low-bias < --high-bias, got {a.low_bias}, {a.high_bias}")
    return a


def train_cell(cfg, hp0: dict, grid: list[dict], theta, residual: bool, ctx: dict, out: Path, name: str) -> dict:
    """Train seeds x sizes x grid settings in ONE vmapped call (:func:`pkd_jax.sweep.train_grid`);
    per size, the rows of :func:`pkd_jax.sweep.grid_rows` over the seeds."""
    seeds, sizes, test = ctx["seeds"], ctx["sizes"], ctx["test"]
    ptm = None
    if theta is not None:
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, ctx["T_p"], ctx["limits"]))(ctx["seed_keys"])
    err, verr, pred, res, t = train_grid(cfg, hp0, grid, ctx["run_keys"], ctx["sys_runs"], ctx["val_runs"],
                                         {"test": test}, REVOLUTE, ptm, theta if residual else None)
    err, pred = err["test"], pred["test"]
    n_t, n_g = len(sizes), len(grid)
    err, verr = err.reshape(seeds, n_t, n_g, -1), verr.reshape(seeds, n_t, n_g)
    pred = pred.reshape(seeds, n_t, n_g, *pred.shape[2:])
    per_size = [grid_rows(err[:, j], verr[:, j], pred[:, j], test) for j in range(n_t)]
    rows = {k: [r[k] for r in per_size] for k in ("base", "val", "base_ens", "val_ens")}
    tc, vc = np.asarray(res.train_curve), np.asarray(res.valid_curve)
    step = n_t * n_g
    curves(tc[::step], vc[::step], f"{name}, T^s = {sizes[0]} (all seeds)", out / f"curves_{name}_Ts{sizes[0]}.png")
    last = (n_t - 1) * n_g
    curves(tc[last::step], vc[last::step], f"{name}, T^s = {sizes[-1]} (all seeds)",
           out / f"curves_{name}_Ts{sizes[-1]}.png")
    return {"rows": rows, "choice": np.stack([r["choice"] for r in per_size], 1).tolist(),
            "rrmse_runs": (100 * err).round(3).tolist(), "valid_rrmse_runs": (100 * verr).round(3).tolist(),
            "timing": t, "stop_epoch": np.asarray(res.stop_epoch).reshape(seeds, n_t, n_g).tolist()}


def main(argv=None) -> dict:
    a = parse(argv)
    t_start = time.time()
    out = Path(a.out)
    store = CellStore(out)
    arm = sim.load_arm()
    key = jax.random.PRNGKey(a.seed)
    k_data, k_pert, k_runs = jax.random.split(key, 3)
    nv_max = n_valid(max(a.sizes), a.valid_frac, a.valid_min)
    noise = None if a.no_noise else sim.NoiseLevels()
    progress(f"simulating {a.seeds} seeds x ({a.pool} + {nv_max}) noisy samples, {a.dense} dense and "
             f"{a.test} test configurations (one MJX call)")
    t0 = time.time()
    data = make_study_sets(arm, k_data, a.seeds, a.pool, nv_max, a.dense, a.test, noise)
    t_data = time.time() - t0

    theta_best = identify(data.dense.q, data.dense.u, data.dense.tau)
    best = avg_rrmse(theta_best, data.test)
    teachers = {}
    for name, target in (("low_bias", a.low_bias), ("high_bias", a.high_bias)):
        th, scale, got = teacher_of_bias(theta_best, target / 100, data.test, jax.random.fold_in(k_pert, 0))
        teachers[name] = dict(theta=th, scale=scale, rrmse=got)
        progress(f"teacher {name}: scale {scale:.4f} -> avg RRMSE {100 * got:.2f} % (best LSQ PTM {100 * best:.2f} %)")

    seeds, sizes = a.seeds, a.sizes
    sys_runs, val_runs = stack_runs(data.pools, data.valids, sizes, a.valid_frac, a.valid_min)
    run_keys = jnp.stack([jax.random.fold_in(jax.random.fold_in(k_runs, s), i)
                          for s in range(seeds) for i in range(len(sizes))])
    seed_keys = jnp.stack([jax.random.fold_in(k_runs, 10_000 + s) for s in range(seeds) for _ in sizes])

    base = {"seeds": seeds, "T_s": list(sizes), "T_p": a.teacher_samples, "max_epochs": a.max_epochs,
            "test": a.test, "dense": a.dense, "pool": a.pool, "valid_frac": a.valid_frac,
            "valid_min": a.valid_min, "noise": None if noise is None else noise._asdict(), "seed": a.seed}
    grid = [PKD_PAPER] + (GRID if a.beyond else [])
    cells = [("LfS", None, LFS, [{}], False)]
    cells += [(f"PKD_{t}", t, PKD, grid, False) for t in teachers]
    if a.beyond:
        cells += [(f"residual_{t}", t, PKD, grid, True) for t in teachers]
    ctx = dict(seeds=seeds, sizes=sizes, run_keys=run_keys, seed_keys=seed_keys, sys_runs=sys_runs,
               val_runs=val_runs, test=data.test, T_p=a.teacher_samples, limits=arm.limits)
    timing, rows_of = {}, {}
    for i, (name, teacher, spec, g, residual) in enumerate(cells):
        cfg = spec["cfg"]._replace(max_epochs=a.max_epochs)
        conf = {**base, "cfg": cfg._asdict(), "hyper": spec["hp"], "grid": g, "residual": residual,
                "teacher": None if teacher is None else {"target": a.low_bias if teacher == "low_bias" else a.high_bias,
                                                         "scale": teachers[teacher]["scale"]}}
        cell = store.get(name, conf)
        if cell is None:
            progress(f"[{i + 1}/{len(cells)}] {name}: {seeds} seeds x {len(sizes)} sizes x {len(g)} settings = "
                     f"{seeds * len(sizes) * len(g)} trainings in one vmapped call")
            th = None if teacher is None else teachers[teacher]["theta"]
            cell = train_cell(cfg, spec["hp"], g, th, residual, ctx, out, name)
            store.put(name, cell, conf)
            t = cell["timing"]
            progress(f"{name}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s; avg RRMSE % "
                     + ", ".join(f"{s}: {r['avg_mean']:.1f}" for s, r in zip(sizes, cell["rows"]["base"])))
        else:
            progress(f"[{i + 1}/{len(cells)}] {name}: finished earlier, reusing {store._path(name)}")
        timing[name] = cell["timing"]
        rows_of[name] = {**cell["rows"], "choice": cell["choice"]}

    def column(rows):
        return {"avg_mean": [r["avg_mean"] for r in rows], "avg_std": [r["avg_std"] for r in rows],
                "per_joint_mean": [r["per_joint_mean"] for r in rows],
                "per_joint_std": [r["per_joint_std"] for r in rows]}

    res_t, lines, csv_rows = {}, [], [["teacher", "method", "T_s", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(6)]]
    for tname, tinfo in teachers.items():
        ptm_err = 100 * np.asarray(rrmse(ptm_predict(tinfo["theta"], data.test.q, data.test.u), data.test.tau))
        ptm_row = {"per_joint_mean": ptm_err.round(3).tolist(), "per_joint_std": [0.0] * 6,
                   "avg_mean": round(float(ptm_err.mean()), 3), "avg_std": 0.0}
        rows = {"PTM": column([ptm_row] * len(sizes)), "LfS": column(rows_of["LfS"]["base"]),
                "PKD": column(rows_of[f"PKD_{tname}"]["base"])}
        if a.beyond:
            rows["LfS-ensemble"] = column(rows_of["LfS"]["base_ens"])
            rows["PKD-val"] = column(rows_of[f"PKD_{tname}"]["val"])
            rows["ensemble"] = column(rows_of[f"PKD_{tname}"]["val_ens"])
            rows["residual"] = column(rows_of[f"residual_{tname}"]["val"])
            rows["residual-ensemble"] = column(rows_of[f"residual_{tname}"]["val_ens"])
            res_extra = {"PKD-val_choice": rows_of[f"PKD_{tname}"]["choice"],
                         "residual_choice": rows_of[f"residual_{tname}"]["choice"], "grid": grid}
        res_t[tname] = {"T_s": list(sizes), **rows, **(res_extra if a.beyond else {}),
                        "teacher": {"perturbation": "theta * (1 + scale * z), z ~ N(0, 1) fixed",
                                    "scale": tinfo["scale"], "target_avg_rrmse": a.low_bias if tname == "low_bias" else a.high_bias,
                                    "avg_rrmse": round(100 * tinfo["rrmse"], 3)}}
        for m in rows:
            for j, s in enumerate(sizes):
                csv_rows.append([tname, m, s, rows[m]["avg_mean"][j], rows[m]["avg_std"][j], *rows[m]["per_joint_mean"][j]])
        data_efficiency(sizes, {m: r for m, r in rows.items() if m != "PTM"},
                        f"simulated MTM, {tname.replace('_', '-')} teacher ({seeds} seeds)",
                        out / f"data_efficiency_{tname}.png", lines={f"PTM ({ptm_row['avg_mean']:.1f} %)": ptm_row["avg_mean"]})
        lines.append(f"{tname} teacher (PTM {ptm_row['avg_mean']:.1f} %): avg RRMSE %, mean +- std over {seeds} seeds")
        lines.append("  " + "T^s".rjust(18) + "".join(f"{s:>14}" for s in sizes))
        for m in [m for m in rows if m != "PTM"]:
            lines.append("  " + m.rjust(18) + "".join(f"{mu:8.1f} +-{sd:4.1f}" for mu, sd in zip(rows[m]["avg_mean"], rows[m]["avg_std"])))

    wall = time.time() - t_start
    results = {"teachers": res_t, "timing": {**timing, "data_s": t_data, "wall_s": wall},
               "best_ptm_avg_rrmse": round(100 * best, 3),
               "config": {**base, "LfS": {"cfg": LFS["cfg"]._asdict(), "hyper": LFS["hp"]},
                          "PKD": {"cfg": PKD["cfg"]._asdict(), "hyper": {**PKD["hp"], **PKD_PAPER}},
                          "beyond_grid": grid if a.beyond else None,
                          "device": str(jax.devices()[0]), "quick": a.quick}}
    atomic_write_json(out / "results.json", results)
    atomic_write_csv(out / "results.csv", csv_rows)
    for m, t in timing.items():
        lines.append(f"  time {m:>14}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['runs']} runs)")
    lines.append(f"  wall {wall:.0f} s (data {t_data:.1f} s) on {jax.devices()[0]}")
    write_table(out, lines)
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
