"""How many poses to record, and which: PKD's test RRMSE against distinct recorded rows for the grid
order, random, space-filling and planned recording policies, under the arm's json teacher and a
teacher identified from the recorded rows only (pkd_jax.studies.pose_efficiency,
docs/pose-efficiency.md).

    python sweeps/pose_efficiency.py --out results/pose_efficiency            # the twin + every shared arm
    python sweeps/pose_efficiency.py --arms MTML_34863 --real-results MTML_34863=results/ev/MTML_34863/results.json
    python sweeps/pose_efficiency.py --quick --arms twin --out results/pose_quick   # smoke run

``--arms``: ``twin`` (the simulated twin MTM, its grid in the recording pattern of the first real
arm found) and/or the names of arm folders under ``--data-dir`` (pool-based: the candidates are
the arm's uniform/N4 rows). One folder per arm under OUT, each with results.json, results.csv,
pose_efficiency_<split>_<teacher>.png, planned_<teacher>_<B>.csv / .png and table.txt;
OUT/summary.json gathers the targets. Cells resume; a cell of other data, rows, teacher or settings
is recomputed (``--recompute``: all).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pkd_jax.experiment.cli import UserError, parse_group, run_cli
from pkd_jax.experiment.store import add_recompute_option, atomic_write_json, progress
from pkd_jax.studies import pose_efficiency as pe

DATA = Path("../shared/data/dfnn4gcc")


def parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = pe.PoseConfig()
    ap.add_argument("--out", default="results/pose_efficiency", help="output folder (one subfolder per arm)")
    ap.add_argument("--data-dir", default=str(DATA), help=f"folder of <ARM>_<SN> arm folders (default {DATA})")
    ap.add_argument("--arms", nargs="+", default=None,
                    help="twin and / or arm folder names under --data-dir (default: twin and every arm with a gc json)")
    ap.add_argument("--real-results", nargs="*", default=[], metavar="ARM=FILE",
                    help="a real-arm study's results.json per arm: its full-grid selected row becomes a line")
    ap.add_argument("--seeds", type=int, default=d.seeds)
    ap.add_argument("--budgets", type=int, nargs="+", default=list(d.budgets), help="distinct recorded rows per cell")
    ap.add_argument("--policies", nargs="+", default=list(d.policies), choices=pe.POLICIES)
    ap.add_argument("--teachers", nargs="+", default=list(d.teachers), choices=pe.TEACHERS,
                    help="json: the arm's dVRK json (the twin: its full grid's least squares); "
                         "rows: least squares of each cell's recorded rows only")
    ap.add_argument("--replicates", type=int, default=d.replicates,
                    help="independent draws of the random rows (and of the twin's space-filling rows)")
    ap.add_argument("--teacher-samples", type=int, default=d.T_p, help="T^p")
    ap.add_argument("--max-epochs", type=int, default=d.max_epochs)
    ap.add_argument("--draws", type=int, default=d.draws, help="bootstrap draws")
    ap.add_argument("--candidates", type=int, default=8192, help="the twin's planner candidates inside the limits")
    ap.add_argument("--seconds-per-row", type=float, default=pe.SECONDS_PER_ROW,
                    help=f"recording time per row for the hours axis (default {pe.SECONDS_PER_ROW:.2f})")
    ap.add_argument("--seed", type=int, default=d.seed)
    ap.add_argument("--group", default="auto",
                    help="members in lock-step groups: 'auto' (default), 'all' (one vmapped call) or a number")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: 2 seeds, 2 replicates, budgets 32 64, T^p 2000, 150 epochs")
    add_recompute_option(ap)
    a = ap.parse_args(argv)
    for name in ("seeds", "replicates", "teacher_samples", "max_epochs", "candidates"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if min(a.budgets) < 1:
        ap.error(f"--budgets must be >= 1, got {min(a.budgets)}")
    a.group = parse_group(ap, a.group)
    if a.draws < 100:
        ap.error(f"--draws must be >= 100, got {a.draws}")
    if not a.seconds_per_row > 0:
        ap.error(f"--seconds-per-row must be > 0, got {a.seconds_per_row}")
    return a


def config(a) -> pe.PoseConfig:
    if a.quick:
        return pe.PoseConfig.quick()._replace(policies=tuple(a.policies), teachers=tuple(a.teachers), seed=a.seed,
                                              group=a.group)
    return pe.PoseConfig(seeds=a.seeds, budgets=tuple(a.budgets), policies=tuple(a.policies),
                         teachers=tuple(a.teachers), replicates=a.replicates, T_p=a.teacher_samples,
                         max_epochs=a.max_epochs, draws=a.draws, seed=a.seed, group=a.group)


def _references(items) -> dict:
    refs = {}
    for it in items:
        if "=" not in it:
            raise UserError(f"--real-results {it!r}: expected ARM=FILE")
        arm, path = it.split("=", 1)
        if not Path(path).is_file():
            raise UserError(f"--real-results {arm}: no file {path}")
        refs[arm] = path
    return refs


def main(argv=None) -> dict:
    a = parse(argv)
    data = Path(a.data_dir)
    real = sorted(p.name for p in data.iterdir() if p.is_dir() and list((p / "real").glob("gc-*.json"))) \
        if data.is_dir() else []
    arms = a.arms or ["twin"] + real
    refs = _references(a.real_results)
    for arm in arms:
        if arm != "twin" and not (data / arm).is_dir():
            raise UserError(f"--arms {arm}: no folder {data / arm}")
    unknown = sorted(set(refs) - set(arms))
    if unknown:
        raise UserError(f"--real-results for {unknown}, which are not among --arms {arms}")
    pc = config(a)
    out = Path(a.out)
    summary = {}
    for arm in arms:
        if arm == "twin":
            pattern = data / real[0] if real else None
            src = pe.twin_source(pattern, seed=a.seed, n_candidates=a.candidates)
        else:
            src = pe.real_source(data / arm)
        ref = pe.reference_from_results(refs[arm], src.name) if arm in refs else None
        r = pe.run(src, pc, out / arm, argv=sys.argv[1:] if argv is None else argv, recompute=a.recompute,
                   reference=ref, seconds_per_row=a.seconds_per_row)
        summary[arm] = {"targets": r["targets"], "wall_s": r["wall_s"], "device": r["config"]["device"]}
    atomic_write_json(out / "summary.json", summary)
    progress(f"summary: {out / 'summary.json'}")
    return summary


if __name__ == "__main__":
    sys.exit(run_cli(main))
