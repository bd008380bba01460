"""Dirty recordings (issue 13): the real-arm study on corrupted copies of one arm, with the
plausibility checks' default exclusion and with ``--keep-outliers``, next to the clean arm.

    python sweeps/dirty_data.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/dirty

Copies (raw recordings left out) go to ``OUT/data``: "spike" (joint 5 reads 59.5 N m in 32
rows of ``uniform/N4``, where its torques are about 0.02 N m), "stuck" (joint 4 reads 0.53 N m
in rows 2048-4095, 3.5 x its safe torque limit), "both". For each copy and the clean arm,
``sweeps/real_mtm.py`` (LfS, PKD, the PTM and the validation-selected row) runs with default
exclusion; the copies also with ``--keep-outliers``. Writes ``OUT/results.json`` (avg RRMSE
per test split, flagged rows, provenance), ``OUT/results.csv`` and ``OUT/table.txt``.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import scipy.io as sio

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.store import atomic_write_csv, atomic_write_json, commit_comment, progress, provenance, write_table

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_mtm  # noqa: E402

TRAIN = "real/uniform/N4/D6_SinCosInput/dual/data/D6_SinCosInput.mat"
SPIKE_ROWS = tuple(int(r) for r in np.sort(np.random.default_rng(13).choice(8192, 32, replace=False)))
SPIKE = (4, 59.5)                   # joint 5 (0-based 4), N m
BLOCK = tuple(range(2048, 4096))
STUCK = (3, 0.53)                   # joint 4 (0-based 3), N m
CORRUPTIONS = {"spike": (True, False), "stuck": (False, True), "both": (True, True)}


def copy_arm(src: Path, dst: Path) -> Path:
    """A writable copy of an arm folder without its raw recordings."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("raw_data"), dirs_exist_ok=True)
    for p in [dst, *dst.rglob("*")]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst


def corrupt(arm_dir: Path, spike: bool = False, stuck: bool = False) -> None:
    """Write the corruptions into the copy's training file (uniform/N4, 8192 rows)."""
    p = Path(arm_dir) / TRAIN
    d = sio.loadmat(str(p))
    y = d["output_mat"].copy()
    if len(y) != 8192:
        raise ValueError(f"{p}: the corruption recipe expects the 8192-row grid, found {len(y)} rows")
    if spike:
        y[list(SPIKE_ROWS), SPIKE[0]] = SPIKE[1]
    if stuck:
        y[list(BLOCK), STUCK[0]] = STUCK[1]
    sio.savemat(str(p), {"input_mat": d["input_mat"], "output_mat": y})


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arm-dir", required=True, help="an <ARM>_<SN> folder with the 8192-row uniform/N4 grid")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--teacher-samples", type=int, default=10000, help="T^p")
    ap.add_argument("--max-epochs", type=int, default=2000)
    a = ap.parse_args(argv)
    if a.seeds < 1 or a.teacher_samples < 1 or a.max_epochs < 1:
        ap.error("--seeds, --teacher-samples and --max-epochs must be >= 1")
    if not (Path(a.arm_dir) / TRAIN).is_file():
        ap.error(f"{a.arm_dir}: no {TRAIN}")
    return a


def runs(a, out: Path) -> dict:
    """name -> (arm folder, extra real_mtm options)."""
    src = Path(a.arm_dir)
    todo = {"clean": (src, [])}
    for name, (spike, stuck) in CORRUPTIONS.items():
        dst = out / "data" / name / src.name
        if not (dst / TRAIN).is_file():
            copy_arm(src, dst)
            corrupt(dst, spike, stuck)
        todo[name] = (dst, [])
        todo[f"{name}, kept"] = (dst, ["--keep-outliers"])
    return todo


def main(argv=None) -> dict:
    t0 = time.time()
    a = parse(argv)
    out = Path(a.out)
    common = ["--seeds", str(a.seeds), "--teacher-samples", str(a.teacher_samples), "--max-epochs",
              str(a.max_epochs), "--no-ablation"]
    table = {}
    for name, (arm, extra) in runs(a, out).items():
        progress(f"== {name}: {arm}")
        r = real_mtm.main(["--arm-dir", str(arm), "--out", str(out / name.replace(", ", "_")), *common, *extra])
        table[name] = {"rrmse": {k: {m: row["avg_mean"] for m, row in rows.items()} for k, rows in r["rrmse"].items()},
                       "selected": r["selection"]["chosen"],
                       "flagged_train_rows": r["data_quality"]["splits"]["uniform/N4"]["flagged_rows"],
                       "excluded": r["data_quality"]["excluded_from_training"]}
    results = {"runs": table, "config": vars(a), "wall_s": round(time.time() - t0, 1), "provenance": provenance(argv)}
    atomic_write_json(out / "results.json", results)
    rows = [["run", "split", "method", "avg_rrmse"]]
    lines = [f"dirty-data study on {Path(a.arm_dir).name}: avg RRMSE % (mean over {a.seeds} seeds)"]
    for name, t in table.items():
        for k, ms in t["rrmse"].items():
            rows += [[name, k, m, v] for m, v in ms.items()]
            lines.append(f"  {name:>12} {k:>14}: " + ", ".join(f"{m} {v:.1f}" for m, v in ms.items())
                         + f"  (flagged training rows {t['flagged_train_rows']}, selected {t['selected']})")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results["provenance"]))
    write_table(out, lines)
    return results


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
