"""The data-efficiency study's results dict from its finished cells (per teacher the PTM row, every
learner's rows and the ``selected`` column chosen on validation) and its files: results.json,
results.csv, one PNG per teacher and the table."""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from pkd_jax.core.metrics import rrmse
from pkd_jax.experiment.learners import Profile
from pkd_jax.experiment.plots import data_efficiency
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.results import column, select_on_valid
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, write_table
from pkd_jax.studies.data_efficiency.cells import Study, pooled_valid
from pkd_jax.studies.data_efficiency.config import FRESH_TEST_SEED
from pkd_jax.teacher.bias import avg_rrmse
from pkd_jax.teacher.mlse4pol import ptm_predict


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
