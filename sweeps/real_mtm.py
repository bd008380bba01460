"""The real-arm offline study (paper Sec. IV-C, Fig. 5): PTM vs LfS vs PKD on one dVRK MTM.

    python sweeps/real_mtm.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/real/MTML_34863

Trains every learner (all seeds in one vmapped call each) on ``uniform/N4``, early-stops on
``random/N160``, tests on ``random/N40`` and ``random/N400`` (an arm in the older layout uses
the random splits it has: MTMR_28002 validates on N10 and tests on N319). The PTM is the
dVRK json one, or identified by least squares on the training set where no json exists.
Also the normalisation ablation (paper Fig. 5b) for PKD. Finished cells are kept in
``OUT/cells``; a rerun skips them. The study itself: :mod:`pkd_jax.studies.real_arm`.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pkd_jax.experiment.cli import add_run_options, check_run_options, run_cli
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.studies.real_arm import RealConfig, assemble, export_path, prepare, report, study_cells, train_cell
from pkd_jax.experiment.store import CellStore, progress, provenance, run_cells


def parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arm-dir", required=True, help="an <ARM>_<SN> folder of the DFNN4GCC layout (holds real/)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--teacher-samples", type=int, default=30000, help="T^p")
    ap.add_argument("--max-epochs", type=int, default=2000)
    ap.add_argument("--no-ablation", action="store_true", help="skip the normalisation ablation")
    ap.add_argument("--export", metavar="DIR", default=None,
                    help="write the PKD model (the seed best on validation) as DIR/<arm>_PKD.npz and, with --beyond, "
                         "the residual-ensemble as DIR/<arm>_residual-ensemble.npz (pkd_jax.deploy.export)")
    ap.add_argument("--beyond", action="store_true",
                    help="also PKD-val (lambda chosen on validation), seed ensembles and the residual student")
    ap.add_argument("--keep-outliers", action="store_true",
                    help="train and validate on the rows the plausibility checks flag (pkd_jax.recordings.quality; "
                         "default: they are excluded and listed in results.json under data_quality)")
    ap.add_argument("--learners", nargs="+", default=(), metavar="NAME",
                    help="run only these learners of the registry (pkd_jax.experiment.learners.LEARNERS; default: all)")
    add_run_options(ap)
    a = ap.parse_args(argv)
    for name in ("seeds", "teacher_samples", "max_epochs"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    check_run_options(ap, a)
    return a


def main(argv=None) -> dict:
    t0 = time.time()
    a = parse(argv)
    rc = RealConfig(seeds=a.seeds, T_p=a.teacher_samples, max_epochs=a.max_epochs, ablation=not a.no_ablation,
                    beyond=a.beyond, chunk=a.chunk or None, group=a.group,
                    teacher_batch=a.teacher_batch, choose_tp=tuple(a.choose_tp), export=a.export,
                    keep_outliers=a.keep_outliers, learners=tuple(a.learners))
    out = Path(a.out)
    store = CellStore(out)
    st = prepare(load_arm_dir(a.arm_dir), rc)
    cells = study_cells(st)
    by_key = {c[0]: c for c in cells}
    for key in by_key:
        p = export_path(st, key)
        if p is not None and not p.exists():
            store.path(key).unlink(missing_ok=True)  # the trained parameters are needed again
    done = run_cells(store, [(c[0], c[3]) for c in cells], lambda k: train_cell(st, by_key[k][1], by_key[k][2], out),
                     lambda k: f"{a.seeds} seeds x {len(by_key[k][2][2])} settings in one jitted call")
    results = assemble(st, cells, done)
    results["wall_s"] = round(time.time() - t0, 1)
    results["provenance"] = provenance(argv)
    report(results, out)
    progress(f"done in {time.time() - t0:.0f} s")
    return results


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
