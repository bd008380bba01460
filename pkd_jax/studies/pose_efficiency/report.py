"""A pose study's results: the intervals of every curve and line (:func:`assemble`), the targets
(:func:`targets`), the figure per test split and teacher (:func:`plot_budgets`) and the report
files (:func:`report`).

Rows per curve: ``PKD`` (the mean over replicates and seeds of one model's RRMSE), ``ensemble``
(the mean over replicates of the seed ensemble's), and under the ``rows`` teacher ``PTM`` (that
teacher alone); the bootstrap intervals resample the replicates, the test poses and the seeds
(:func:`pkd_jax.experiment.intervals.bootstrap_replicates`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pkd_jax.core.types import Samples
from pkd_jax.experiment.intervals import (
    bootstrap_replicates,
    bootstrap_replicates_difference,
    bootstrap_row,
    row_errors,
)
from pkd_jax.experiment.results import read_real_results
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, write_table
from pkd_jax.studies.pose_efficiency.config import PAIRS, SECONDS_PER_ROW
from pkd_jax.studies.pose_efficiency.training import Prepared, member_predictions_of, teacher_predictions_of


def reference_from_results(path: str | Path, arm: str) -> dict:
    """{split: {"value", "row", "source", "commit"}}: the full-grid ``selected`` row of a real-arm
    study's results.json (``sweeps/real_arm.py``) of the same arm, per test split."""
    r = read_real_results(path, arm)
    try:
        chosen = r["selection"]["chosen"]
        commit = (r.get("provenance") or {}).get("commit")
        return {k: {"value": float(t["selected"]["avg_mean"]), "row": chosen, "source": str(path), "commit": commit}
                for k, t in r["rrmse"].items() if "selected" in t}
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a real-arm study's results.json (no {e})") from None


def _errors(pred, s: Samples):
    return row_errors(pred, np.asarray(s.tau), np.asarray(s.mask))


def _groups(done: dict) -> dict:
    """{teacher: {policy: {budget: [keys by replicate]}}} of every budget cell."""
    by: dict = {}
    for key, c in done.items():
        if c["policy"] == "full":
            continue
        by.setdefault(c["teacher"], {}).setdefault(c["policy"], {}).setdefault(int(c["budget"]), []).append(
            (int(c["replicate"]), key))
    return {t: {pol: {b: [k for _, k in sorted(v)] for b, v in sorted(cur.items())} for pol, cur in pols.items()}
            for t, pols in by.items()}


def assemble(prep: Prepared, done: dict, out: Path, reference: dict | None = None) -> dict:
    """{split: {teacher: {"lines", "curves", "differences"}}}. Lines: the teacher (``PTM``; under
    ``rows`` the full grid's least squares), the full grid's PKD and seed ensemble, the reference
    ``selected`` row where given. Curves, per policy and budget: ``PKD`` (mean over replicates and
    seeds of one model's RRMSE), ``ensemble`` (mean over replicates of the seed ensemble's), under
    the ``rows`` teacher ``PTM`` (the B rows' teacher alone), with bootstrap intervals over
    replicates, test poses and seeds. Differences (paired over poses, seed index and, where both
    have as many, replicate): every policy minus the full grid, the policies of :data:`PAIRS`,
    and under ``rows`` each policy's rows - json teacher."""
    src, pc = prep.src, prep.pc
    by = _groups(done)
    source = {key: c.get("same_as", key) for key, c in done.items()}
    members = {k: member_predictions_of(out, k) for k in set(source.values())}     # each file read once
    teachers = {k: teacher_predictions_of(out, k) for k in set(source.values())}
    res = {}
    for k, s in src.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:
            continue
        errs = {}
        for key in done:
            p, tp = members[source[key]][k], teachers[source[key]][k]
            errs[key] = {"PKD": _errors(p, s), "ensemble": _errors(p.mean(0), s), "PTM": _errors(tp, s)}
        res[k] = {}
        for t in pc.teachers:
            full = f"full_{t}"
            lines = {"PTM": bootstrap_row(errs[full]["PTM"], pc.draws, seed=1),
                     "full-grid PKD": bootstrap_row(errs[full]["PKD"], pc.draws, seed=1),
                     "full-grid PKD ensemble": bootstrap_row(errs[full]["ensemble"], pc.draws, seed=1)}
            if reference and k in reference:
                lines["full-grid selected"] = {**reference[k], "ci95": None}
            kinds = ("PKD", "ensemble", "PTM") if t == "rows" else ("PKD", "ensemble")
            cur_of = by.get(t, {})
            curves = {pol: {str(b): {row: bootstrap_replicates([errs[x][row] for x in keys], pc.draws, seed=1)
                                     for row in kinds} for b, keys in cur.items()} for pol, cur in cur_of.items()}

            def diff(ka, kb, rows=("PKD", "ensemble")):
                return {row: bootstrap_replicates_difference([errs[x][row] for x in ka], [errs[x][row] for x in kb],
                                                             pc.draws, seed=2) for row in rows}

            diffs = {f"{pol} - full grid": {str(b): diff(keys, [full]) for b, keys in cur.items()}
                     for pol, cur in cur_of.items()}
            for x, y in PAIRS:
                if x in cur_of and y in cur_of:
                    diffs[f"{x} - {y}"] = {str(b): diff(cur_of[x][b], cur_of[y][b])
                                           for b in sorted(set(cur_of[x]) & set(cur_of[y]))}
            if t == "rows" and "json" in by:
                for pol, cur in cur_of.items():
                    other = by["json"].get(pol, {})
                    diffs[f"{pol}: rows - json teacher"] = {str(b): diff(keys, other[b]) for b, keys in cur.items()
                                                            if b in other}
            res[k][t] = {"lines": lines, "curves": curves, "differences": diffs}
    return res


def targets(split_res: dict, within: float = 0.5, compare_up_to: int = 512, need: int = 2,
            seconds_per_row: float = SECONDS_PER_ROW) -> dict:
    """The study's targets on one test split and teacher, whatever they show. Per opponent of
    the planner (``random``, ``spacefill``): the planned seed ensemble minus the opponent's at
    every budget <= ``compare_up_to`` (paired differences with their intervals), ``no_worse_everywhere``
    (every difference <= 0), ``better_with_interval_at`` (the budgets whose interval lies below
    0) and ``met`` (no worse everywhere and below 0 at ``need`` budgets at least). Per policy,
    ``smallest_budget_within``: the smallest budget whose ensemble minus the full grid's ensemble
    is at most ``within`` points (the paired difference, its interval, the recording time at
    ``seconds_per_row``), None if none is."""
    lines, diffs = split_res["lines"], split_res["differences"]
    out = {"reference": "full-grid PKD ensemble", "reference_value": lines["full-grid PKD ensemble"]["value"]}
    for opp in ("random", "spacefill"):
        d = {b: v["ensemble"] for b, v in diffs.get(f"planned - {opp}", {}).items() if int(b) <= compare_up_to}
        if d:
            better = [int(b) for b, v in d.items() if v["ci95"][1] < 0]
            worse = bool(any(v["value"] > 0 for v in d.values()))
            out[f"planned_vs_{opp}"] = {"differences": {b: {"value": v["value"], "ci95": v["ci95"]} for b, v in d.items()},
                                        "no_worse_everywhere": not worse, "better_with_interval_at": better,
                                        "met": bool(not worse and len(better) >= need)}
    smallest = {}
    for name, d in diffs.items():
        if not name.endswith(" - full grid"):
            continue
        hit = next(((b, v["ensemble"]) for b, v in sorted(d.items(), key=lambda x: int(x[0]))
                    if v["ensemble"]["value"] <= within), None)
        smallest[name[:-len(" - full grid")]] = None if hit is None else {
            "budget": int(hit[0]), "difference": hit[1]["value"], "ci95": hit[1]["ci95"],
            "recording_min": round(int(hit[0]) * seconds_per_row / 60, 1)}
    out["smallest_budget_within"] = smallest
    return out


def plot_budgets(png: Path, split_res: dict, title: str, seconds_per_row: float = SECONDS_PER_ROW) -> Path:
    """RRMSE against recorded rows (log scale), one curve per policy (the seed ensemble solid with
    its 95 % interval, the per-seed mean dashed, the rows' own teacher dash-dotted where there is
    one), the lines dotted; a top axis in hours of recording at ``seconds_per_row`` (a Figure,
    no pyplot state)."""
    fig = Figure(figsize=(7.5, 4.8))
    ax = fig.subplots()
    colours = {"grid": "C0", "random": "C1", "spacefill": "C2", "planned": "C3"}
    for pol, cur in split_res["curves"].items():
        b = np.asarray([int(x) for x in cur])
        ens = np.asarray([cur[x]["ensemble"]["value"] for x in cur])
        lo = np.asarray([cur[x]["ensemble"]["ci95"][0] for x in cur])
        hi = np.asarray([cur[x]["ensemble"]["ci95"][1] for x in cur])
        per = np.asarray([cur[x]["PKD"]["value"] for x in cur])
        c = colours.get(pol, None)
        ax.plot(b, ens, "-o", c=c, ms=4, label=f"{pol} (seed ensemble)")
        ax.fill_between(b, lo, hi, color=c, alpha=0.15, lw=0)
        ax.plot(b, per, "--", c=c, lw=1, alpha=0.8, label=f"{pol} (PKD, mean over seeds)")
        if all("PTM" in cur[x] for x in cur):
            ax.plot(b, [cur[x]["PTM"]["value"] for x in cur], "-.", c=c, lw=0.8, alpha=0.7,
                    label=f"{pol} (its rows' teacher)")
    for i, (name, ln) in enumerate(split_res["lines"].items()):
        ax.axhline(ln["value"], ls=":", c=f"C{4 + i}", lw=1.2, label=f"{name} {ln['value']:.1f} %")
    ax.set_xscale("log", base=2)
    ticks = sorted({int(b) for cur in split_res["curves"].values() for b in cur})
    ax.set_xticks(ticks, [f"{b}\n{b * seconds_per_row / 3600:.2g} h" for b in ticks])
    ax.minorticks_off()
    ax.set_xlabel(f"recorded rows (recording time at {seconds_per_row:.2f} s a row)")
    ax.set_ylabel("avg RRMSE over joints (%)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    return Path(png)


def _ci(v: dict) -> str:
    return f"[{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}]"


def report(results: dict, out: Path) -> str:
    """results.json, results.csv (commit in its first line), one PNG per test split and teacher,
    table.txt."""
    atomic_write_json(out / "results.json", results)
    sec = results["config"]["seconds_per_row"]
    rows = [["split", "teacher", "policy", "rows", "row", "value", "ci95_lo", "ci95_hi", "replicates", "recording_h"]]
    lines = [f"{results['arm']}: avg RRMSE % on the test splits against distinct recorded rows "
             f"({results['config']['seeds']} seeds on the same rows per cell, {results['config']['replicates']} "
             f"replicates of the random rows; 95 % bootstrap intervals over replicates, poses and seeds); "
             f"per policy and budget: ensemble (PKD) [the rows' teacher]"]
    for k, per_teacher in results["splits"].items():
        for t, r in per_teacher.items():
            lines.append(f"  {k}, teacher {t}: " + ", ".join(f"{n} {v['value']:.1f}" for n, v in r["lines"].items()))
            for n, v in r["lines"].items():
                rows.append([k, t, n, "", "line", v["value"], *(v["ci95"] or ["", ""]), "", ""])
            for pol, cur in r["curves"].items():
                for b, v in cur.items():
                    for row, x in v.items():
                        rows.append([k, t, pol, b, row, x["value"], *x["ci95"], x["replicates"],
                                     round(int(b) * sec / 3600, 3)])
                lines.append(f"    {pol:>9}: " + "  ".join(
                    f"{b}: {v['ensemble']['value']:.1f} ({v['PKD']['value']:.1f})"
                    + (f" [{v['PTM']['value']:.1f}]" if "PTM" in v else "") for b, v in cur.items()))
            for name, d in r["differences"].items():
                lines.append(f"    {name} (ensemble): " + "  ".join(
                    f"{b}: {v['ensemble']['value']:+.1f} {_ci(v['ensemble'])}" for b, v in d.items()))
            tg = results["targets"].get(k, {}).get(t, {})
            if tg.get("smallest_budget_within"):
                lines.append("    smallest budget within 0.5 of the full-grid PKD ensemble: " + "; ".join(
                    f"{p} " + ("none" if v is None else f"{v['budget']} ({v['difference']:+.1f} "
                                                         f"[{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}], "
                                                         f"{v['recording_min']:.0f} min)")
                    for p, v in tg["smallest_budget_within"].items()))
            for opp in ("random", "spacefill"):
                if f"planned_vs_{opp}" in tg:
                    v = tg[f"planned_vs_{opp}"]
                    lines.append(f"    target: planned no worse than {opp} at every budget <= 512 and below it with "
                                 f"the interval at 2 budgets: {'met' if v['met'] else 'missed'} (interval below 0 at "
                                 f"{v['better_with_interval_at'] or 'no budget'})")
            plot_budgets(out / f"pose_efficiency_{k}_{t}.png", r,
                         f"{results['arm']}: test split {k}, teacher {t}, PKD by recording policy", sec)
    for key, tm in results["timing"].items():
        lines.append(f"  time {key:>22}: compile {tm['compile_s']:.1f} s, run {tm['run_s']:.1f} s")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    return write_table(out, lines)


__all__ = ["assemble", "plot_budgets", "reference_from_results", "report", "targets"]
