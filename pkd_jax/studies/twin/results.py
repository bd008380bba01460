"""The twin study's report: ``calibration.json``, ``calibration.csv``, the two per-joint bar plots
(direction part, outside-the-basis error) and ``table.txt`` with the replay against each compared
real arm."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pkd_jax.experiment.plots import bars_per_joint
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, write_table
from pkd_jax.studies.twin import replay as rpl

QUANTITIES = ("rms_tau", "rms_d", "d_ratio", "beyond_basis_valid")


def _bar(values) -> dict:
    v = np.asarray(values, np.float64)
    return {"per_joint_mean": v.tolist(), "per_joint_std": [0.0] * len(v), "avg_mean": float(v.mean()), "avg_std": 0.0}


def _measured_rows(results: dict) -> dict:
    rows = {f"real {k}": v for k, v in results["real"].items()}
    if results.get("left_out"):
        rows[f"real {results['left_out']['arm']} (left out)"] = results["left_out"]["measurement"]
    return {**rows, **{f"sim {k}": v for k, v in results["sim"].items()}}


def _beyond_bars(results: dict) -> dict:
    """The grid fits' outside-the-basis RRMSE (%), each real arm's json PTM beside it, and the twin's target."""
    out = {}
    for k, v in _measured_rows(results).items():
        out[k] = _bar(100.0 * np.asarray(v["beyond_basis_valid"]))
        if v.get("json_ptm_valid") is not None:
            out[f"{k} json PTM"] = _bar(100.0 * np.asarray(v["json_ptm_valid"]))
    tg = results["twin_derived"]["targets"]
    out[f"twin target ({tg['beyond_basis_rule']})"] = _bar(100.0 * np.asarray(tg["beyond_basis_valid"]))
    return out


def _fig(v: dict | None) -> str:
    if v is None:
        return "absent"
    return f"{v['mean']:5.1f}" + (f" +- {v['std']:.1f}" if v["std"] else "")


def comparison_lines(results: dict) -> list[str]:
    """table.txt's lines of the replay against each compared real arm, per test split."""
    lines = []
    seeds = results["config"]["seeds"]
    for arm, c in results["comparison"].items():
        ref = c["lfs_pkd_reference"]
        if not isinstance(ref, str):
            ref = f"{ref['file']} (commit {ref['commit']}{', uncommitted changes' if ref.get('dirty') else ''})"
        how = f"replay mean +- std over {seeds} seeds" if results["config"]["replay"] else "no replay (--no-replay)"
        lines.append(f"the twin's replay vs {arm} ({c['role']}; avg RRMSE %, {how}; LfS / PKD of {arm}: {ref})")
        for split, s in c["splits"].items():
            lines.append(f"  {arm} {split} ({s['rows']} rows) against the replay's 400-sample measured test set:")
            lines.append(f"    {'method':8} {'replay':>13} {'real':>13} {'ratio':>6}  within +-{100 * s['tolerance']:.0f} %")
            for m in rpl.METHODS:
                r = s[m]
                ratio = "  -" if r["ratio"] is None else f"{r['ratio']:6.2f}"
                within = "-" if r["within"] is None else ("yes" if r["within"] else "NO")
                lines.append(f"    {m:8} {_fig(r['replay']):>13} {_fig(r['real']):>13} {ratio:>6}  {within}")
            b = s["PKD_below_LfS"]
            word = lambda x: "-" if x is None else ("yes" if x else "no")
            lines.append(f"    PKD < LfS: replay {word(b['replay'])}, real {word(b['real'])}")
    return lines


def report(results: dict, out: Path) -> None:
    """``out/calibration.json``, ``calibration.csv``, the two PNGs and ``table.txt`` of ``results``."""
    out = Path(out)
    atomic_write_json(out / "calibration.json", results)
    head = ["kind", "arm", "quantity"] + [f"J{j + 1}" for j in range(6)] + ["avg"]
    rows, lines = [head], ["per joint J1..J6: d/tau = rms_d / rms_tau, beyond = LSQ MLSE4POL RRMSE on validation %"]
    for name, r in _measured_rows(results).items():
        kind, arm = name.split(" ", 1)
        for q in QUANTITIES:
            rows.append([kind, arm, q, *np.round(r[q], 5), round(float(np.mean(r[q])), 5)])
        lines.append(f"  {name:24} d/tau " + " ".join(f"{x:5.3f}" for x in r["d_ratio"])
                     + "   beyond " + " ".join(f"{100 * x:5.1f}" for x in r["beyond_basis_valid"]))
        if r.get("json_ptm_valid") is not None:
            rows.append([kind, arm, "json_ptm_valid", *np.round(r["json_ptm_valid"], 5),
                         round(float(np.mean(r["json_ptm_valid"])), 5)])
            lines.append(f"  {'':24} {'':35}   json PTM " + " ".join(f"{100 * x:5.1f}" for x in r["json_ptm_valid"]))
    tg = results["twin_derived"]["targets"]
    lines.append(f"  twin target ({tg['beyond_basis_rule']} rule, from {tg['arms']}): d/tau "
                 + " ".join(f"{x:5.3f}" for x in tg["d_ratio"]) + "   beyond "
                 + " ".join(f"{100 * x:5.1f}" for x in tg["beyond_basis_valid"]))
    lines.append("replay (RRMSE % on the measured 400-sample test set; noiseless in brackets):")
    for arm, r in results["sim"].items():
        for m, v in r.get("replay", {}).items():
            avg, nl = (v["avg"], v["noiseless"]["avg"]) if m == "PTM" else (v["avg_mean"], v["noiseless"]["avg_mean"])
            pj = v["per_joint"] if m == "PTM" else v["per_joint_mean"]
            rows.append(["replay", arm, m, *np.round(pj, 3), round(avg, 3)])
            std = "" if m == "PTM" else f" +- {v['avg_std']:.1f}"
            lines.append(f"  {arm:6} {m:4} {avg:5.1f}{std} ({nl:.1f})   " + " ".join(f"{x:5.1f}" for x in pj))
    lines.append("at rest, tau_c = (tau+ + tau-) / 2 (avg RRMSE %): against the measured test torques | against the "
                 "noiseless tau_c | against the gravity term alone")
    for arm, r in results["sim"].items():
        rp = r.get("replay", {})
        if "rest_floor" in r:
            lines.append(f"  {arm:6} floor (the noiseless tau_c itself) {r['rest_floor']['avg_mean']:5.1f}")
        for m, v in rp.items():
            a = v.get("at_rest") if isinstance(v, dict) else None
            if a:
                lines.append(f"  {arm:6} {m:12} " + " | ".join(f"{a[k]['avg_mean']:5.1f} +- {a[k]['avg_std']:.1f}"
                                                             for k in ("rest", "tau_c", "gravity")))
    lines += comparison_lines(results)
    lines.append(f"fitted: {results['roles']['fitted']}")
    lines.append(f"predicted: {results['roles']['predicted']}")
    prov = results.get("provenance", {})
    lines.append(f"  wall {results['timing']['wall_s']:.0f} s; commit {prov.get('commit')}"
                 + (" (uncommitted changes)" if prov.get("dirty") else ""))
    atomic_write_csv(out / "calibration.csv", rows, commit_comment(prov))
    bars_per_joint({k: _bar(v["d_ratio"]) for k, v in _measured_rows(results).items()},
                   "direction part rms_d / rms_tau", out / "calibration_d_ratio.png", ylabel="rms_d / rms_tau")
    bars_per_joint(_beyond_bars(results), "beyond the MLSE4POL basis (validation): grid fits, json PTMs, the twin's target",
                   out / "calibration_beyond_basis.png", ylabel="RRMSE (%)")
    write_table(out, lines)
