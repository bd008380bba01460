"""The real-arm offline study (paper Sec. IV-C, Fig. 5): PTM vs LfS vs PKD on one dVRK MTM.

    python sweeps/real_mtm.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/real/MTML_34863

Trains LfS and PKD (all seeds in one vmapped call each) on ``uniform/N4``, early-stops on
``random/N160``, tests on ``random/N40`` and ``random/N400`` (an arm in the older layout uses
the random splits it has: MTMR_28002 validates on N10 and tests on N319). The PTM is the
dVRK json one, or identified by least squares on the training set where no json exists.
Also the normalisation ablation (paper Fig. 5b) for PKD. Finished cells are kept in
``OUT/cells``; a rerun skips them.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.controller import settings_from_dvrk
from pkd_jax.data import REVOLUTE, load_arm_dir
from pkd_jax.deploy import export_ensemble, export_model
from pkd_jax.metrics import rrmse
from pkd_jax.plots import bars_per_joint, curves
from pkd_jax.sweep import (CellStore, add_run_options, check_run_options, atomic_write_csv, atomic_write_json, choose_on_valid, grid_rows, progress,
                           ensemble_rrmse, summarise, train_grid, with_teacher_sizes, write_table)
from pkd_jax.teacher import from_dvrk_json, identify, ptm_predict, sample_ptm
from pkd_jax.train import TrainConfig

# The reference implementation's settings on real arms (LfS: lr 0.06; PKD: lr 0.01, additive
# loss with lambda 2 -> 1.5 over 30 epochs), patience 30, Adam with coupled wd 1e-4.
LFS = dict(cfg=TrainConfig(method="lfs"), hp=dict(lr=0.06, weight_decay=1e-4))
PKD = dict(cfg=TrainConfig(method="pkd", mix="additive"),
           hp=dict(lr=0.01, weight_decay=1e-4, lam0=2.0, lam1=1.5, lam_steps=30.0))
PKD_REF = dict(lam0=2.0, lam1=1.5, lam_steps=30.0)
GRID = [dict(lam0=1.0, lam1=0.5, lam_steps=30.0), dict(lam0=0.5, lam1=0.1, lam_steps=50.0),
        dict(lam0=0.2, lam1=0.0, lam_steps=50.0), dict(lam0=4.0, lam1=3.0, lam_steps=30.0)]
"""--beyond: additive lambda schedules trained with the reference one in the same vmapped call;
"PKD-val" picks per seed the one with the lowest RRMSE on the validation split."""
RESIDUAL = dict(cfg=PKD["cfg"]._replace(zero_output_layer=True, stop_after_ramp=True), hp=PKD["hp"])
"""--beyond: the residual student PTM + net, PKD's settings and grid; its output layers start at 0
(it starts as its teacher) and it does not stop before its lambda ramp ends (as
pkd_jax.simstudy.RESIDUAL)."""
ABLATION = {"none": (False, False), "input": (True, False), "output": (False, True), "both": (True, True)}


def pick_splits(splits: dict) -> tuple[str, list[str]]:
    """(validation split, test splits) of an arm folder."""
    if "random/N160" in splits:
        valid = "random/N160"
    else:
        rnd = sorted((k for k in splits if k.startswith("random/")), key=lambda k: splits[k].q.shape[0])
        if len(rnd) < 2:
            raise ValueError(f"need a validation and a test split under random/, found {rnd}")
        valid = rnd[0]
    tests = [k for k in ("random/N40", "random/N400") if k in splits]
    if not tests:
        tests = [k for k in splits if k.startswith("random/") and k != valid]
    return valid, tests


def identify_on_valid(train, valid):
    """Least-squares PTM with polynomial order and ridge chosen on the validation set.

    (A 4-point-per-joint grid cannot determine 4th-order polynomials; an unregularised fit
    extrapolates wildly between the grid points.)
    """
    best = None
    for deg in (1, 2, 3, 4):
        for ridge in (1e-6, 1e-4, 1e-2, 1e-1):
            th = identify(train.q, train.u, train.tau, degrees=[deg] * 6, ridge=ridge)
            err = float(np.mean(rrmse(ptm_predict(th, valid.q, valid.u), valid.tau)))
            if best is None or err < best[0]:
                best = (err, th, {"degree": deg, "ridge": ridge, "valid_avg_rrmse": 100 * err})
    return best[1], best[2]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arm-dir", required=True, help="an <ARM>_<SN> folder of the DFNN4GCC layout (holds real/)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--teacher-samples", type=int, default=30000, help="T^p")
    ap.add_argument("--max-epochs", type=int, default=2000)
    ap.add_argument("--no-ablation", action="store_true", help="skip the normalisation ablation")
    ap.add_argument("--export", metavar="DIR", default=None,
                    help="write the PKD model (the seed best on validation) as DIR/<arm>_PKD.npz and, with --beyond, "
                         "the residual-ensemble as DIR/<arm>_residual-ensemble.npz (pkd_jax.deploy)")
    ap.add_argument("--beyond", action="store_true",
                    help="also PKD-val (lambda chosen on validation), seed ensembles and the residual student")
    add_run_options(ap)
    a = ap.parse_args(argv)
    if a.seeds < 1:
        ap.error("--seeds must be >= 1")
    check_run_options(ap, a)
    if a.teacher_samples < 1:
        ap.error("--teacher-samples must be >= 1")

    out = Path(a.out)
    store = CellStore(out)
    arm = load_arm_dir(a.arm_dir)
    valid_name, test_names = pick_splits(arm.splits)
    train, valid = arm.splits["uniform/N4"], arm.splits[valid_name]
    tests = {k.split("/")[-1]: arm.splits[k] for k in test_names}
    progress(f"{arm.name}: train uniform/N4 ({train.q.shape[0]}), valid {valid_name} ({valid.q.shape[0]}), "
             f"tests {', '.join(f'{k} ({v.q.shape[0]})' for k, v in tests.items())}; limits {arm.limits_source}")

    if arm.gc_json is not None:
        theta, ptm_info = from_dvrk_json(arm.gc_json), {"source": arm.gc_json.name}
    else:
        theta, ptm_info = identify_on_valid(train, valid)
        ptm_info["source"] = "least squares on uniform/N4, order and ridge chosen on " + valid_name
    progress(f"PTM: {ptm_info}")

    seeds = np.arange(a.seeds)
    keys = jax.vmap(jax.random.PRNGKey)(seeds)
    init_keys, ptm_keys = jax.vmap(lambda k: jax.random.split(k))(keys).transpose(1, 0, 2)
    ptm_sets = jax.vmap(lambda k: sample_ptm(k, theta, a.teacher_samples, arm.limits))(ptm_keys)

    base = {"arm": arm.name, "seeds": a.seeds, "T_p": a.teacher_samples, "max_epochs": a.max_epochs}
    rrmse_table = {k: {} for k in tests}
    rrmse_table_ptm = {k: summarise(np.asarray(rrmse(ptm_predict(theta, s.q, s.u), s.tau))[None]) for k, s in tests.items()}
    for k in tests:
        rrmse_table[k]["PTM"] = rrmse_table_ptm[k]
    timing, choices, confs = {}, {}, {}

    grid = with_teacher_sizes([PKD_REF] + (GRID if a.beyond else []), a.choose_tp, a.teacher_samples)
    cells = [("LfS", LFS["cfg"], LFS["hp"], [{}], False), ("PKD", PKD["cfg"], PKD["hp"], grid, False)]
    if not a.no_ablation:
        for name, (ni, no) in ABLATION.items():
            if name != "both":
                cells.append((f"PKD_norm_{name}", PKD["cfg"]._replace(normalise_inputs=ni, normalise_outputs=no),
                              PKD["hp"], [{}], False))
    if a.beyond:
        cells.append(("residual", RESIDUAL["cfg"], RESIDUAL["hp"], grid, True))

    def per_seed(s):
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (a.seeds,) + x.shape), s)

    ablation = {k: {} for k in tests}
    for name, cfg, hp, g, residual in cells:
        cfg = cfg._replace(max_epochs=a.max_epochs)
        conf = {**base, "cfg": cfg._asdict(), "hyper": hp, "grid": g, "residual": residual}
        confs[name] = conf
        cell = store.get(name, conf)
        export_name = {"PKD": "PKD", "residual": "residual-ensemble"}.get(name)
        export_path = None if a.export is None or export_name is None else Path(a.export) / f"{arm.name}_{export_name}.npz"
        if export_path is not None and not export_path.exists():
            cell = None  # the trained parameters are needed again
        if cell is not None and a.beyond and name in ("PKD", "residual") and "ens_pred" not in cell:
            cell = None  # stored before the ensembles' predictions were kept
        if cell is None:
            progress(f"training {name}: {a.seeds} seeds x {len(g)} settings in one vmapped call")
            err, verr, pred, res, t = train_grid(cfg, hp, g, init_keys, per_seed(train), per_seed(valid), tests,
                                                 REVOLUTE, ptm_sets if cfg.method == "pkd" else None,
                                                 theta if residual else None, chunk=a.chunk or None)
            rows = {k: grid_rows(err[k], verr, pred[k], s) for k, s in tests.items()}
            if name == "PKD" and export_path is not None:
                best = int(np.argmin(verr[:, 0]))  # the paper's schedule, the seed best on validation
                member = lambda tree: jax.tree.map(lambda x: x[best * len(g)], tree)  # noqa: E731
                settings, defaulted = settings_from_dvrk(arm.gc_controller)
                export_model(export_path, member(res.params), member(res.stats), REVOLUTE, arm.limits, settings,
                             {"arm": arm.name, "method": "PKD", "seed": best, "hyper": {**hp, **g[0]},
                              "valid_split": valid_name, "controller_defaulted": defaulted})
                progress(f"exported the PKD model of seed {best} to {export_path} "
                         f"(controller settings defaulted: {defaulted or 'none'})")
            if name == "residual" and export_path is not None:
                # the residual-ensemble row as ONE predictor: every seed's schedule chosen on validation,
                # the mean of their nets on top of the PTM
                choice = choose_on_valid(verr)
                runs = np.arange(a.seeds) * len(g) + choice
                sel = lambda tree: jax.tree.map(lambda x: x[runs], tree)  # noqa: E731
                settings, defaulted = settings_from_dvrk(arm.gc_controller)
                export_ensemble(export_path, sel(res.params), sel(res.stats), REVOLUTE, arm.limits, settings,
                                {"arm": arm.name, "method": "residual-ensemble", "seeds": a.seeds,
                                 "grid_choice": [g[int(c)] for c in choice], "hyper": hp, "valid_split": valid_name,
                                 "ptm": ptm_info, "controller_defaulted": defaulted}, base=theta)
                progress(f"exported the residual-ensemble ({a.seeds} members on the PTM) to {export_path}")
            cell = {"rows": rows, "timing": t, "stop_epoch": np.asarray(res.stop_epoch).tolist(),
                    "best_epoch": np.asarray(res.best_epoch).tolist()}
            if name in ("PKD", "residual") and a.beyond:
                # the ensemble's mean prediction per test split, for the PKD + residual combination
                pick = choose_on_valid(verr)
                cell["ens_pred"] = {k: pred[k][np.arange(a.seeds), pick].mean(0).astype(np.float32).tolist()
                                    for k in tests}
            store.put(name, cell, conf)
            cell = store.get(name, conf)
            n_g = len(g)
            curves(np.asarray(res.train_curve)[::n_g], np.asarray(res.valid_curve)[::n_g], f"{arm.name} {name}",
                   out / f"curves_{name}.png")
            progress(f"{name}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s, "
                     f"epochs {cell['stop_epoch']}")
        else:
            progress(f"{name}: finished earlier, reusing {store._path(name)}")
        timing[name] = cell["timing"]
        for k in tests:
            r = cell["rows"][k]
            if name.startswith("PKD_norm_"):
                ablation[k][name.removeprefix("PKD_norm_")] = r["base"]
                continue
            if name == "residual":
                rrmse_table[k]["residual"], rrmse_table[k]["residual-ensemble"] = r["val"], r["val_ens"]
                continue
            rrmse_table[k][name] = r["base"]
            if name == "PKD" and not a.no_ablation:
                ablation[k]["both"] = r["base"]
            if a.beyond and name == "LfS":
                rrmse_table[k]["LfS-ensemble"] = r["base_ens"]
            if a.beyond and name == "PKD":
                rrmse_table[k]["PKD-val"], rrmse_table[k]["ensemble"] = r["val"], r["val_ens"]
                choices[k] = {"PKD-val": r["choice"]}

    if a.beyond:
        # PKD-val ensemble and residual-ensemble together: the mean of all 2 x seeds members
        ens = {name: store.get(name, confs[name])["ens_pred"] for name in ("PKD", "residual")}
        for k, ts in tests.items():
            both = np.stack([np.asarray(ens["PKD"][k]), np.asarray(ens["residual"][k])])
            rrmse_table[k]["PKD+residual-ensemble"] = summarise(ensemble_rrmse(both, ts.tau, ts.mask)[None])

    results = {"arm": arm.name, "rrmse": rrmse_table, "timing": timing,
               "config": {**base, "LfS": {"cfg": LFS["cfg"]._asdict(), "hyper": LFS["hp"]},
                          "PKD": {"cfg": PKD["cfg"]._asdict(), "hyper": PKD["hp"]},
                          "valid_split": valid_name, "test_splits": test_names,
                          "limits_source": arm.limits_source, "PTM": ptm_info,
                          "device": str(jax.devices()[0]), "beyond_grid": grid if a.beyond else None}}
    if a.beyond:
        results["choices"] = choices
    if not a.no_ablation:
        results["normalisation_ablation"] = ablation
    atomic_write_json(out / "results.json", results)

    rows = [["split", "method", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(6)] + [f"J{j + 1}_std" for j in range(6)]]
    for k, tab in rrmse_table.items():
        for m, r in tab.items():
            rows.append([k, m, r["avg_mean"], r["avg_std"], *r["per_joint_mean"], *r["per_joint_std"]])
        for m, r in ablation.get(k, {}).items():
            rows.append([k, f"PKD_norm_{m}", r["avg_mean"], r["avg_std"], *r["per_joint_mean"], *r["per_joint_std"]])
    lines = []
    atomic_write_csv(out / "results.csv", rows)
    for k, tab in rrmse_table.items():
        bars_per_joint(tab, f"{arm.name}, test {k} (mean +- std over {a.seeds} seeds)", out / f"rrmse_{k}.png")
        if ablation.get(k):
            bars_per_joint(ablation[k], f"{arm.name}, PKD normalisation ablation, {k}", out / f"ablation_{k}.png")

    lines.append(f"{arm.name}: avg RRMSE % (mean +- std over {a.seeds} seeds); per joint J1..J6")
    for k, tab in rrmse_table.items():
        for m, r in list(tab.items()) + [(f"norm:{n}", v) for n, v in ablation.get(k, {}).items()]:
            pj = " ".join(f"{v:5.1f}" for v in r["per_joint_mean"])
            lines.append(f"  {k:>5} {m:>11}: {r['avg_mean']:5.1f} +- {r['avg_std']:4.1f}   [{pj}]")
    for m, t in timing.items():
        lines.append(f"  time {m:>16}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['runs']} runs)")
    write_table(out, lines)
    return results


if __name__ == "__main__":
    t0 = time.time()
    main(sys.argv[1:])
    progress(f"done in {time.time() - t0:.0f} s")
