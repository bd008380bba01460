"""The results of a real-arm study from its cells: every row per split in the pose's direction
and at rest, the ``selected`` row chosen on the selection rows by the score of the controller
that runs it, intervals and the band; and the report (results.json, CSV, figures, table).
"""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from pkd_jax.deploy import console
from pkd_jax.experiment.learners import Profile
from pkd_jax.experiment.plots import bars_per_joint, direction_and_rest
from pkd_jax.experiment.protocols import REAL
from pkd_jax.experiment.results import (
    DEPLOYED_RULE,
    deployed_score,
    select_on_valid,
)
from pkd_jax.experiment.store import (
    atomic_write_csv,
    atomic_write_json,
    commit_comment,
    members_path,
    write_table,
)
from pkd_jax.studies.real_arm.bands import uncertainty
from pkd_jax.studies.real_arm.cells import SELECT, VALID, Cell, row_intervals, rows_of, test_informed_rows
from pkd_jax.studies.real_arm.rest import both_directions, controller_settings, rest_intervals, rest_table
from pkd_jax.studies.real_arm.sources import RealStudy


def assemble(st: RealStudy, cells: list[Cell], done: dict, prof: Profile = REAL, out: Path | None = None) -> dict:
    """The results dict: per test split the PTM row and every learner's rows (registry names),
    and the ``selected`` row: among the candidates (every row of the table, the PTM and the
    ensembles included, less the test-informed rows) the one with the lowest avg RRMSE on the
    selection rows, which no run has seen; the ablation table, choices, timing, configuration
    and, where the cells' members are at ``out``, bootstrap intervals of the headline rows."""
    v_table, _ = rows_of(st, cells, done, VALID, st.valid)
    s_table, _ = rows_of(st, cells, done, SELECT, st.select)
    fenced = test_informed_rows(st, cells)
    members = out is not None and all(members_path(out, c.key).exists() for c in cells)
    both = both_directions(st, cells, out) if members else None
    s_rest = rest_table(st, cells, done, both, SELECT) if members else None
    scores_dir = {m: r["avg_mean"] for m, r in s_table.items() if m not in fenced}
    if members:   # the score of the controller that runs the row (DEPLOYED_RULE)
        scores_rest = {m: s_rest[m]["avg_mean"] for m in scores_dir}
        scores = {m: deployed_score(scores_dir[m], scores_rest[m]) for m in scores_dir}
    else:
        scores_rest, scores = None, scores_dir
    chosen, score = select_on_valid(scores)
    table, rest, ablation, choices = {}, {}, {}, {}
    for k, s in st.tests.items():
        table[k], ablation[k] = rows_of(st, cells, done, k, s)
        table[k]["selected"] = table[k][chosen]
        if members:
            rest[k] = rest_table(st, cells, done, both, k)
            rest[k]["selected"] = rest[k][chosen]
        choices[k] = {dict(c.learner.row_names(True))["val"]: done[c.key]["rows"][k]["choice"]
                      for c in cells if len(c.spec[2]) > 1 and "val" in dict(c.learner.row_names(True))}
    grid = next((c.spec[2] for c in cells if c.key == "PKD"), None)
    score_rule = (f"lowest score on the selection rows: {DEPLOYED_RULE}" if members else
                  "lowest avg RRMSE in the pose's direction on the selection rows (the members, needed at rest, "
                  "are not at hand)")
    rule = st.rule or (f"{score_rule}; the selection rows: the odd rows of {st.valid_name}; early stopping and "
                       f"grid choices on its even rows")
    if st.rule:
        rule = f"{rule}; score: {score_rule}"
    settings, defaulted = controller_settings(st)
    results = {"arm": st.arm.name, "rrmse": table, "timing": {k: done[k]["timing"] for k in done},
               "selection": {"rule": rule, "chosen": chosen, "select_avg_rrmse": score, "scores": scores,
                             "scores_direction": scores_dir, "scores_rest": scores_rest,
                             "fenced": fenced,
                             "early_stopping_scores": {m: r["avg_mean"] for m, r in v_table.items()},
                             "fenced_scores": {m: s_table[m]["avg_mean"] for m in fenced if m in s_table},
                             "fenced_scores_rest": {m: s_rest[m]["avg_mean"] for m in fenced if m in s_rest}
                             if members else None},
               "test_informed": {**{m: {"test_informed": True, "reason": why} for m, why in fenced.items()},
                                 **{m: {"test_informed": True, "reason": why, "confirmed": conf, "candidate": True}
                                    for m, (why, conf) in test_informed_rows(st, cells, confirmed=True).items()}},
               "config": {**st.base, **{o: {"cfg": prof.cfg[o]._asdict(), "hyper": prof.hp[o]} for o in prof.cfg},
                          "grids": prof.grid, "valid_split": st.valid_name,
                          "test_splits": list(st.tests),
                          "limits_source": st.arm.limits_source, "PTM": st.ptm_info,
                          "device": str(jax.devices()[0]), "beyond_grid": grid if st.rc.beyond else None}}
    if members:
        results["rrmse_rest"] = rest
        results["rest"] = {"what": "the controller at rest: eq. 23 with xi = 0, tau_c = (tau+ + tau-) / 2 (eq. 21), "
                                   "clamped to the safe torque limits, against the measured holding torque; an "
                                   "ensemble's tau_c is its members' mean, clamped once",
                           "safe_torque_limits": {"lower": np.asarray(settings.tau_lower).tolist(),
                                                  "upper": np.asarray(settings.tau_upper).tolist()},
                           "limits_source": ("defaults: " + ", ".join(defaulted)) if defaulted else "the arm's gc json"}
    results["data_quality"] = {**st.quality.to_json(), "excluded_from_training": not st.rc.keep_outliers}
    if st.rc.beyond:
        results["choices"] = choices
    if st.rc.ablation:
        results["normalisation_ablation"] = ablation
    if members:
        results["intervals"] = row_intervals(st, cells, done, out, chosen)
        results["intervals_rest"] = rest_intervals(st, cells, done, both, chosen)
        u = uncertainty(st, cells, done, out)
        if u is not None:
            results["uncertainty"] = u
    return results


def report(results: dict, out: Path) -> str:
    """results.json, results.csv (commit in its first line), per-split bar charts, table.txt."""
    atomic_write_json(out / "results.json", results)
    seeds, name = results["config"]["seeds"], results["arm"]
    ablation = results.get("normalisation_ablation", {})
    n_j = len(next(iter(next(iter(results["rrmse"].values())).values()))["per_joint_mean"])
    rest_all = results.get("rrmse_rest", {})
    head = (["split", "method", "avg_mean", "avg_std"] + [f"J{j + 1}_mean" for j in range(n_j)]
            + [f"J{j + 1}_std" for j in range(n_j)] + ["rest_avg_mean", "rest_avg_std"]
            + [f"rest_J{j + 1}_mean" for j in range(n_j)] + [f"rest_J{j + 1}_std" for j in range(n_j)])
    rows, lines = [head], [f"{name}: avg RRMSE % (mean +- std over {seeds} seeds); per joint J1..J6; "
                           f"in the pose's direction | at rest (eq. 23 with xi = 0, clamped)"]
    for k, tab in results["rrmse"].items():
        rest = rest_all.get(k, {})
        both = list(tab.items()) + [(f"PKD_norm_{n}", v) for n, v in ablation.get(k, {}).items()]
        for m, r in both:
            rr = rest.get(m)
            rows.append([k, m, r["avg_mean"], r["avg_std"], *r["per_joint_mean"], *r["per_joint_std"],
                         *([rr["avg_mean"], rr["avg_std"], *rr["per_joint_mean"], *rr["per_joint_std"]] if rr
                           else [""] * (2 + 2 * n_j))])
            pj = " ".join(f"{v:5.1f}" for v in r["per_joint_mean"])
            at = ("   | rest " + f"{rr['avg_mean']:5.1f} +- {rr['avg_std']:4.1f}   ["
                  + " ".join(f"{v:5.1f}" for v in rr["per_joint_mean"]) + "]") if rr else ""
            lines.append(f"  {k:>5} {m.replace('PKD_norm_', 'norm:'):>11}: {r['avg_mean']:5.1f} +- {r['avg_std']:4.1f}   "
                         f"[{pj}]{at}")
        bars_per_joint(tab, f"{name}, test {k} (mean +- std over {seeds} seeds)", out / f"rrmse_{k}.png")
        if rest:
            bars_per_joint(rest, f"{name}, test {k} at rest (tau_c, clamped; mean +- std over {seeds} seeds)",
                           out / f"rrmse_rest_{k}.png")
            direction_and_rest({m: tab[m] for m in rest}, rest, f"{name}, test {k}: avg RRMSE in the pose's "
                               f"direction and at rest", out / f"direction_rest_{k}.png")
        if ablation.get(k):
            bars_per_joint(ablation[k], f"{name}, PKD normalisation ablation, {k}", out / f"ablation_{k}.png")
    sel = results["selection"]
    lines.append(f"  selected: {sel['chosen']} (avg RRMSE {sel['select_avg_rrmse']:.1f} % on the selection rows; "
                 f"{sel['rule']})")
    if sel.get("scores_rest"):
        lines.append("  selection-split scores in the pose's direction / at rest: " + ", ".join(
            f"{m} {sel['scores_direction'][m]:.1f} / {sel['scores_rest'][m]:.1f}" for m in sel["scores"]))
    lines.append("  selection-split scores: " + ", ".join(f"{m} {v:.1f}" for m, v in sorted(sel["scores"].items(),
                                                                                          key=lambda kv: kv[1])))
    if "exported_dvrk_json" in results:
        ex = results["exported_dvrk_json"]
        for k, v in ex["test_avg_rrmse"].items():
            lines.append(f"  {k}: exported gc json {v['exported_json']:.1f} %, the dVRK tool's json {v['dvrk_tool_json']:.1f} %, "
                         f"the selected model {v['selected_model']:.1f} % ({ex['path']})")
            d = ex.get("intervals", {}).get(k, {}).get("exported - tool")
            if d:
                lines.append(f"    exported - tool json: {d['value']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"
                             f"{'' if d['excludes_0'] else '  (includes 0)'}")
        for mode in console.MODES:
            for k, v in ex.get("console", {}).get(mode, {}).items():
                d = v["exported - tool"]
                lines.append(f"  {k} on the console, {mode}: exported gc json {v['exported_json']:.1f} %, the tool's json "
                             f"{v['dvrk_tool_json']:.1f} %, the selected model {v['selected_model']:.1f} %; exported - tool "
                             f"{d['value']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]; clamped per joint: exported "
                             f"{v['clamped_fraction']['exported_json']}, tool {v['clamped_fraction']['dvrk_tool_json']}")
        if "choice" in ex:
            c = ex["choice"]
            lines.append(f"  exported json chosen on the selection rows: {c['chosen']}, fallback joints "
                         f"{c['fallback_joints']}; selection avg RRMSE {100 * c['final']['select_avg_rrmse']:.1f} % vs the "
                         f"tool's {100 * c['tool']['select_avg_rrmse']:.1f} %; largest difference to the tool over the "
                         f"console's travel (N m) {ex['max_difference_to_tool_over_console_travel'].get('max_abs_Nm')}")
    for m, why in sel["fenced"].items():
        lines.append(f"  test-informed, not a candidate: {m} ({why})")
    u = results.get("uncertainty")
    for k, r in (u or {}).get("splits", {}).items():
        lines.append(f"  {k}: the {u['members']} members' {100 * u['level']:.0f} % band (scaled on the selection rows): "
                     f"coverage {100 * r['test']['coverage_avg']:.1f} % (selection rows "
                     f"{100 * r['selection']['coverage_avg']:.1f} %), width / RMS torque {r['test']['sharpness_avg']:.2f}")
        c = r.get("against_constant_bands")
        if c:
            b = c["bands"]
            lines.append("    bands scaled on the selection rows, coverage [95 %] and width / RMS torque: " + "; ".join(
                f"{n} {100 * b[n]['coverage_avg']:.1f} % [{100 * b[n]['coverage_avg_ci95'][0]:.1f}, "
                f"{100 * b[n]['coverage_avg_ci95'][1]:.1f}] {b[n]['width_avg']:.2f}" for n in ("learned", "constant", "teacher")))
            e = c["equal_coverage"]
            lines.append(f"    at equal coverage on the test rows (oracle): width learned / constant "
                         f"{e['ratio_learned_over_constant_avg']:.2f}; rank correlation of spread and |error| "
                         f"{c['ranking']['spearman_avg']} {c['ranking']['spearman_avg_ci95']}")
    for key, what in (("intervals", ""), ("intervals_rest", " at rest")):
        for k, iv in results.get(key, {}).items():
            lines.append(f"  {k}{what}: 95 % bootstrap intervals over test poses and seeds:")
            for m, r in iv["rows"].items():
                lines.append(f"    {m:>24}: {r['value']:5.1f} [{r['ci95'][0]:.1f}, {r['ci95'][1]:.1f}]")
            for m, d in iv["differences"].items():
                lines.append(f"    {m:>24}: {d['value']:+5.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"
                             f"{'' if d['excludes_0'] else '  (includes 0)'}")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    for m, t in results["timing"].items():
        lines.append(f"  time {m:>16}: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['runs']} runs)")
    return write_table(out, lines)
