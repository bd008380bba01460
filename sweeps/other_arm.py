"""The simulated data-efficiency study (paper Sec. IV-B, Fig. 4) on another arm: a 7-DOF arm.

    python sweeps/other_arm.py --out results/arm7 [--quick] [--beyond]

``sweeps/data_efficiency.py`` on the packaged 7-DOF arm (``pkd_jax/robots/arm7.xml``, a
KUKA-iiwa-like serial arm with its own springs and two stiff cables; ``docs/other-arm.md``),
nothing downloaded at run time. The teacher is the same kind of model as the MTM's MLSE4POL:
a gravity potential regressor from the arm's kinematics (:func:`pkd_jax.regressors.dh_potential_basis`
of its DH table, base parameters only) plus per-joint degree-4 polynomials per direction,
identified by least squares on dense noiseless ground truth. Then, as in data_efficiency.py:
a low-bias and a high-bias teacher (every parameter scaled by (1 + s z), s by bisection to
``--low-bias`` / ``--high-bias`` avg RRMSE on the test set), LfS and PKD (and with
``--beyond`` PKD-val, seed ensembles and the residual student) over T^s and seeds, one vmapped
call per method and teacher, RRMSE on a noiseless test set.

Writes ``OUT/results.json`` (the schema of data_efficiency.py, plus ``arm``, ``magnitudes`` and
the best teacher's per-joint error), ``OUT/results.csv`` (columns J1..J7), ``OUT/table.txt``,
``OUT/data_efficiency_<teacher>.png`` and learning curves. Finished cells are kept in
``OUT/cells/``; a rerun skips them.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax import sim
from pkd_jax.metrics import rrmse
from pkd_jax.plots import curves, data_efficiency
from pkd_jax.regressors import dh_potential_basis
from pkd_jax.robots.arm7 import ARM7_DH, ARM7_NOISE, load_arm7
from pkd_jax.sampling import sample_q
from pkd_jax.simstudy import make_study_sets, n_valid, stack_runs, teacher_of_bias
from pkd_jax.sweep import (CellStore, atomic_write_csv, atomic_write_json, grid_rows, progress, train_grid,
                           write_table)
from pkd_jax.teacher import identify, ptm_predict, sample_ptm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data_efficiency as study  # noqa: E402
from data_efficiency import GRID, LFS, PKD, PKD_PAPER  # noqa: E402  (the study's settings)

ARM = "arm7"
DEFAULT_SIZES = (10, 50, 100, 500, 1000, 5000)
QUICK = dict(seeds=2, sizes=(10, 100, 1000), teacher_samples=5000, max_epochs=300, test=1000, dense=3000)


def parse(argv):
    """The command line of sweeps/data_efficiency.py, with this arm's --quick sizes."""
    return study.parse(argv, quick=QUICK, description=__doc__)


# ------------------------------------------------------------------ teachers with a given psi
def rrmse_fn(s, psi):
    """Jitted ``theta -> (n,)`` RRMSE of the teacher (basis ``psi``) on the set ``s``."""
    return jax.jit(lambda th: rrmse(ptm_predict(th, s.q, s.u, psi), s.tau, s.mask))


def train_cell(cfg, hp0: dict, grid: list[dict], theta, residual: bool, ctx: dict, out: Path, name: str) -> dict:
    """``data_efficiency.train_cell`` for this arm: seeds x sizes x grid settings in ONE
    vmapped call, teacher samples from the arm's limits and basis."""
    seeds, sizes, test, psi = ctx["seeds"], ctx["sizes"], ctx["test"], ctx["psi"]
    ptm = None
    if theta is not None:
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, ctx["T_p"], ctx["limits"], psi))(ctx["seed_keys"])
    err, verr, pred, res, t = train_grid(cfg, hp0, grid, ctx["run_keys"], ctx["sys_runs"], ctx["val_runs"],
                                         {"test": test}, cfg.revolute, ptm, theta if residual else None, psi)
    err, pred = err["test"], pred["test"]
    n_t, n_g = len(sizes), len(grid)
    err, verr = err.reshape(seeds, n_t, n_g, -1), verr.reshape(seeds, n_t, n_g)
    pred = pred.reshape(seeds, n_t, n_g, *pred.shape[2:])
    per_size = [grid_rows(err[:, j], verr[:, j], pred[:, j], test) for j in range(n_t)]
    rows = {k: [r[k] for r in per_size] for k in ("base", "val", "base_ens", "val_ens")}
    tc, vc = np.asarray(res.train_curve), np.asarray(res.valid_curve)
    step = n_t * n_g
    curves(tc[::step], vc[::step], f"{ARM} {name}, T^s = {sizes[0]} (all seeds)", out / f"curves_{name}_Ts{sizes[0]}.png")
    last = (n_t - 1) * n_g
    curves(tc[last::step], vc[last::step], f"{ARM} {name}, T^s = {sizes[-1]} (all seeds)",
           out / f"curves_{name}_Ts{sizes[-1]}.png")
    return {"rows": rows, "choice": np.stack([r["choice"] for r in per_size], 1).tolist(),
            "rrmse_runs": (100 * err).round(3).tolist(), "valid_rrmse_runs": (100 * verr).round(3).tolist(),
            "timing": t, "stop_epoch": np.asarray(res.stop_epoch).reshape(seeds, n_t, n_g).tolist()}


def magnitudes(arm, key, n_rows: int) -> dict:
    """RMS per joint (N*m) of gravity g, the spring / cable disturbance eps_c and the friction
    magnitude d over ``n_rows`` random configurations inside the limits."""
    q = sample_q(key, n_rows, arm.limits)
    rms = lambda x: np.sqrt(np.mean(np.asarray(x, np.float64) ** 2, axis=0)).round(4).tolist()  # noqa: E731
    return {"configs": n_rows, "g": rms(sim.gravity(arm, q)), "eps_c": rms(sim.passive(arm, q)),
            "d": rms(sim.friction_magnitude(arm, q))}


def main(argv=None) -> dict:
    a = parse(argv)
    t_start = time.time()
    out = Path(a.out)
    store = CellStore(out)
    arm = load_arm7()
    n_j = arm.n
    revolute = (True,) * n_j
    psi = dh_potential_basis(ARM7_DH, independent=True)
    key = jax.random.PRNGKey(a.seed)
    k_data, k_pert, k_runs = jax.random.split(key, 3)
    nv_max = n_valid(max(a.sizes), a.valid_frac, a.valid_min)
    noise = None if a.no_noise else ARM7_NOISE
    progress(f"{ARM}: simulating {a.seeds} seeds x ({a.pool} + {nv_max}) noisy samples, {a.dense} dense and "
             f"{a.test} test configurations (one MJX call)")
    t0 = time.time()
    data = make_study_sets(arm, k_data, a.seeds, a.pool, nv_max, a.dense, a.test, noise)
    t_data = time.time() - t0
    # same row count as the study's call: same padded shape, no new compilation
    mags = magnitudes(arm, jax.random.fold_in(k_data, 2_000_003), a.seeds * (a.pool + nv_max) + a.dense + a.test)
    progress("RMS per joint (N m): g " + " ".join(f"{x:.3g}" for x in mags["g"]) + " | eps_c "
             + " ".join(f"{x:.3g}" for x in mags["eps_c"]) + " | d " + " ".join(f"{x:.3g}" for x in mags["d"]))

    theta_best = identify(data.dense.q, data.dense.u, data.dense.tau, psi=psi)
    best_joint = np.asarray(rrmse_fn(data.test, psi)(theta_best), np.float64)
    best = float(best_joint.mean())
    progress(f"best LSQ teacher ({len(psi.columns)} gravity parameters {', '.join(psi.names)} + "
             f"2 x {n_j} x 5 polynomial coefficients): avg RRMSE {100 * best:.2f} %, per joint "
             + " ".join(f"{100 * x:.1f}" for x in best_joint))
    teachers = {}
    for name, target in (("low_bias", a.low_bias), ("high_bias", a.high_bias)):
        th, scale, got = teacher_of_bias(theta_best, target / 100, data.test, jax.random.fold_in(k_pert, 0), psi=psi)
        teachers[name] = dict(theta=th, scale=scale, rrmse=got)
        progress(f"teacher {name}: scale {scale:.4f} -> avg RRMSE {100 * got:.2f} % (best LSQ PTM {100 * best:.2f} %)")

    seeds, sizes = a.seeds, a.sizes
    sys_runs, val_runs = stack_runs(data.pools, data.valids, sizes, a.valid_frac, a.valid_min)
    run_keys = jnp.stack([jax.random.fold_in(jax.random.fold_in(k_runs, s), i)
                          for s in range(seeds) for i in range(len(sizes))])
    seed_keys = jnp.stack([jax.random.fold_in(k_runs, 10_000 + s) for s in range(seeds) for _ in sizes])

    base = {"arm": ARM, "seeds": seeds, "T_s": list(sizes), "T_p": a.teacher_samples, "max_epochs": a.max_epochs,
            "test": a.test, "dense": a.dense, "pool": a.pool, "valid_frac": a.valid_frac,
            "valid_min": a.valid_min, "noise": None if noise is None else noise._asdict(), "seed": a.seed,
            "psi": list(psi.names)}
    grid = [PKD_PAPER] + (GRID if a.beyond else [])
    lfs = dict(cfg=LFS["cfg"]._replace(revolute=revolute), hp=LFS["hp"])
    pkd = dict(cfg=PKD["cfg"]._replace(revolute=revolute), hp=PKD["hp"])
    cells = [("LfS", None, lfs, [{}], False)]
    cells += [(f"PKD_{t}", t, pkd, grid, False) for t in teachers]
    if a.beyond:
        cells += [(f"residual_{t}", t, pkd, grid, True) for t in teachers]
    ctx = dict(seeds=seeds, sizes=sizes, run_keys=run_keys, seed_keys=seed_keys, sys_runs=sys_runs,
               val_runs=val_runs, test=data.test, T_p=a.teacher_samples, limits=arm.limits, psi=psi)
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

    res_t, lines = {}, []
    csv_rows = [["teacher", "method", "T_s", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(n_j)]]
    test_err = rrmse_fn(data.test, psi)
    for tname, tinfo in teachers.items():
        ptm_err = 100 * np.asarray(test_err(tinfo["theta"]), np.float64)
        ptm_row = {"per_joint_mean": ptm_err.round(3).tolist(), "per_joint_std": [0.0] * n_j,
                   "avg_mean": round(float(ptm_err.mean()), 3), "avg_std": 0.0}
        rows = {"PTM": column([ptm_row] * len(sizes)), "LfS": column(rows_of["LfS"]["base"]),
                "PKD": column(rows_of[f"PKD_{tname}"]["base"])}
        extra = {}
        if a.beyond:
            rows["LfS-ensemble"] = column(rows_of["LfS"]["base_ens"])
            rows["PKD-val"] = column(rows_of[f"PKD_{tname}"]["val"])
            rows["ensemble"] = column(rows_of[f"PKD_{tname}"]["val_ens"])
            rows["residual"] = column(rows_of[f"residual_{tname}"]["val"])
            rows["residual-ensemble"] = column(rows_of[f"residual_{tname}"]["val_ens"])
            extra = {"PKD-val_choice": rows_of[f"PKD_{tname}"]["choice"],
                     "residual_choice": rows_of[f"residual_{tname}"]["choice"], "grid": grid}
        res_t[tname] = {"T_s": list(sizes), **rows, **extra,
                        "teacher": {"perturbation": "theta * (1 + scale * z), z ~ N(0, 1) fixed",
                                    "scale": tinfo["scale"],
                                    "target_avg_rrmse": a.low_bias if tname == "low_bias" else a.high_bias,
                                    "avg_rrmse": round(100 * tinfo["rrmse"], 3)}}
        for m in rows:
            for j, s in enumerate(sizes):
                csv_rows.append([tname, m, s, rows[m]["avg_mean"][j], rows[m]["avg_std"][j], *rows[m]["per_joint_mean"][j]])
        data_efficiency(sizes, {m: r for m, r in rows.items() if m != "PTM"},
                        f"simulated 7-DOF arm, {tname.replace('_', '-')} teacher ({seeds} seeds)",
                        out / f"data_efficiency_{tname}.png", lines={f"PTM ({ptm_row['avg_mean']:.1f} %)": ptm_row["avg_mean"]})
        lines.append(f"{ARM}, {tname} teacher (PTM {ptm_row['avg_mean']:.1f} %): avg RRMSE %, mean +- std over {seeds} seeds")
        lines.append("  " + "T^s".rjust(18) + "".join(f"{s:>14}" for s in sizes))
        for m in [m for m in rows if m != "PTM"]:
            lines.append("  " + m.rjust(18) + "".join(f"{mu:8.1f} +-{sd:4.1f}" for mu, sd in zip(rows[m]["avg_mean"], rows[m]["avg_std"])))

    wall = time.time() - t_start
    results = {"teachers": res_t, "timing": {**timing, "data_s": t_data, "wall_s": wall},
               "best_ptm_avg_rrmse": round(100 * best, 3),
               "best_ptm_per_joint": (100 * best_joint).round(3).tolist(),
               "arm": {"name": ARM, "joints": list(arm.joint_names), "psi": list(psi.names),
                       "n_gravity_params": len(psi.columns)},
               "magnitudes": mags,
               "config": {**base, "LfS": {"cfg": lfs["cfg"]._asdict(), "hyper": LFS["hp"]},
                          "PKD": {"cfg": pkd["cfg"]._asdict(), "hyper": {**PKD["hp"], **PKD_PAPER}},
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
