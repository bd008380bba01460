"""The drift study's report: results.json, results.csv, one bar plot per pose set and the table;
the paper's Table I beside it."""
from __future__ import annotations

from pathlib import Path

from pkd_jax.experiment.plots import bars_per_joint
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, write_table

PAPER_TABLE1 = {"note": "real MTMs, paper Table I: joint drift in deg averaged over 6 joints, mean +- std, MTM 1/2/3",
                "PTM": [[0.7, 2.4], [2.0, 2.9], [1.3, 0.5]], "LfS": [[6.1, 14.9], [5.5, 12.8], [6.9, 6.7]],
                "PKD": [[1.0, 5.7], [2.1, 5.2], [2.0, 7.2]]}
PLOTTED = ("PTM", "PTM_lsq", "LfS", "PKD", "residual", "residual-ensemble", "potential", "potential-PKD")


def report(results: dict, out: Path) -> None:
    """results.json, results.csv (the commit in its first line), one bar plot per pose set and
    the table (printed and saved as table.txt)."""
    out = Path(out)
    atomic_write_json(out / "results.json", results)
    duration = results["config"]["drift"]["duration"]
    per_set = {"random": results["controllers"], **{k: v["controllers"] for k, v in results["real_points"].items()}}
    n_j = len(next(iter(results["controllers"].values()))["joint_drift_deg_mean"])
    rows = [["set", "controller", "members", "points", "avg_deg_mean", "avg_deg_std", "tip_mm_mean", "tip_deg_mean",
             "unsafe_points"] + [f"J{j + 1}_deg_mean" for j in range(n_j)] + [f"J{j + 1}_deg_std" for j in range(n_j)]]
    lines = [f"drift after {duration} s (deg, mean +- std over members x poses; unsafe = safety stops)"]
    for k, tab in per_set.items():
        n_pts = results["sets"][k]["points"]
        lines.append(f"  {k} ({n_pts} poses)")
        for n, r in tab.items():
            rows.append([k, n, r["members"], r["points"], r["avg_deg_mean"], r["avg_deg_std"], r["tip_mm_mean"],
                         r["tip_deg_mean"], r["unsafe_points"], *r["joint_drift_deg_mean"], *r["joint_drift_deg_std"]])
            lines.append(f"    {n:>13}: avg {r['avg_deg_mean']:7.3f} +- {r['avg_deg_std']:7.3f}  tip {r['tip_mm_mean']:7.2f} mm "
                         f"{r['tip_deg_mean']:6.2f} deg  unsafe {r['unsafe_points']}/{r['points']}")
        table = {n: {"per_joint_mean": r["joint_drift_deg_mean"], "per_joint_std": r["joint_drift_deg_std"],
                     "avg_mean": r["avg_deg_mean"], "avg_std": r["avg_deg_std"]} for n, r in tab.items() if n in PLOTTED}
        bars_per_joint(table, f"simulated drift test, {k} poses ({n_pts}), {duration} s",
                       out / f"drift_{k}.png", ylabel="joint drift (deg)")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    t, tm = results["timing"]["rollout"], results["timing"]
    lines.append(f"  rollout: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s, {t['envs']} envs x "
                 f"{t['physics_steps']} steps on {t['backend']}; wall {tm['wall_s']:.0f} s")
    write_table(out, lines)
