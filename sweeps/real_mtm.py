"""The real-arm offline study (paper Sec. IV-C, Fig. 5): PTM vs LfS vs PKD on one dVRK MTM.

    python sweeps/real_mtm.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/real/MTML_34863
    python sweeps/real_mtm.py --dvrk-session SESSION_DIR [--arm-dir ARM_DIR] --out results/session \
        --export models --export-dvrk-json

Trains every learner (all seeds in one vmapped call each) on ``uniform/N4``, early-stops on the
even rows of ``random/N160``, chooses the ``selected`` row on its odd rows and tests on
``random/N40`` and ``random/N400`` (an arm in the older layout uses the random splits it has:
MTMR_28002 validates on N10 and tests on N319). The PTM is the dVRK json one, or identified by
least squares on the training set where no json exists. ``--dvrk-session``: train on the recordings
the dVRK gravity-compensation tool made (its session folder), its json the teacher, early stopping
and selection on held-out sweeps of the session; ``--arm-dir`` then only tests (its random splits). Also the
normalisation ablation (paper Fig. 5b) for PKD. Finished cells are kept in ``OUT/cells``; a rerun skips them. The
study itself: :mod:`pkd_jax.studies.real_arm`.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pkd_jax.experiment.cli import add_run_options, check_run_options, run_cli
from pkd_jax.experiment.store import add_recompute_option
from pkd_jax.studies.real_arm import RealConfig, recordings_arm, run

D = RealConfig()


def parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--arm-dir", help="an <ARM>_<SN> folder of the DFNN4GCC layout (holds real/); with --dvrk-session "
                                       "its random splits are the tests")
    src.add_argument("--recordings", type=Path, metavar="FILE",
                     help="recordings of any arm as CSV or .npz (docs/interchange.md): q1..qn (rad), u1..un, tau1..taun "
                          "(N m), split = train / valid / test...")
    ap.add_argument("--dvrk-session", type=Path, default=None, metavar="DIR",
                    help="a session folder of the dVRK gravity-compensation tool (dataCollection_info.json, "
                         "gc-<ARM>-<SN>.json, Train_Joint<k>/data_pos|data_neg/*.mat): train on its sweeps "
                         "(pkd_jax.recordings.dvrk_session)")
    ap.add_argument("--mjcf", type=Path, default=None,
                    help="with --recordings: the arm's MJCF (hinge joints in the recordings' order); the teacher's "
                         "gravity basis is derived from it (default: the MTM's basis, for 6 joints)")
    ap.add_argument("--limits-json", type=Path, default=None,
                    help="with --recordings: a dVRK dataCollection_config_customized.json with the joint limits "
                         "(default: the MJCF's joint ranges, else read off the data)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--seeds", type=int, default=D.seeds)
    ap.add_argument("--teacher-samples", type=int, default=D.T_p, help="T^p")
    ap.add_argument("--max-epochs", type=int, default=D.max_epochs)
    ap.add_argument("--no-ablation", action="store_true", help="skip the normalisation ablation")
    ap.add_argument("--export", metavar="DIR", default=None,
                    help="write the selected row's model as DIR/<arm>_selected.npz (pkd_jax.deploy.export; its "
                         "metadata names the row, the rule and the selection scores)")
    ap.add_argument("--export-dvrk-json", action="store_true",
                    help="with --export: also the selected model as DIR/gc-<ARM>-<SN>.json, its MLSE4POL fit written into "
                         "a copy of the arm's own gc json, which the dVRK console loads (pkd_jax.deploy.dvrk_json)")
    ap.add_argument("--beyond", action="store_true",
                    help="also PKD-val (lambda chosen on validation), seed ensembles and the residual student")
    ap.add_argument("--keep-outliers", action="store_true",
                    help="train and validate on the rows the plausibility checks flag (pkd_jax.recordings.quality; "
                         "default: they are excluded and listed in results.json under data_quality)")
    ap.add_argument("--learners", nargs="+", default=(), metavar="NAME",
                    help="run only these learners of the registry (pkd_jax.experiment.learners.LEARNERS; default: all)")
    ap.add_argument("--draws", type=int, default=D.draws, help="bootstrap replicates of the test intervals")
    add_run_options(ap)
    add_recompute_option(ap)
    a = ap.parse_args(argv)
    for name in ("seeds", "teacher_samples", "max_epochs"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.draws < 100:
        ap.error(f"--draws must be >= 100, got {a.draws}")
    check_run_options(ap, a)
    if a.arm_dir is None and a.recordings is None and a.dvrk_session is None:
        ap.error("give --arm-dir, --recordings or --dvrk-session")
    if a.dvrk_session is not None and a.recordings is not None:
        ap.error("--dvrk-session trains on the session; --recordings cannot go with it (--arm-dir may, for tests)")
    if a.export_dvrk_json and a.export is None:
        ap.error("--export-dvrk-json needs --export DIR")
    if a.recordings is None and (a.mjcf is not None or a.limits_json is not None):
        ap.error("--mjcf and --limits-json go with --recordings")
    return a


def config(a: argparse.Namespace) -> RealConfig:
    return RealConfig(seeds=a.seeds, T_p=a.teacher_samples, max_epochs=a.max_epochs, ablation=not a.no_ablation,
                      beyond=a.beyond, chunk=a.chunk or None, group=a.group, teacher_batch=a.teacher_batch,
                      choose_tp=tuple(a.choose_tp), export=a.export, export_dvrk_json=a.export_dvrk_json,
                      keep_outliers=a.keep_outliers,
                      learners=tuple(a.learners), draws=a.draws)


def main(argv=None) -> dict:
    a = parse(argv)
    if a.recordings is None:
        return run(a.arm_dir, config(a), a.out, argv, recompute=a.recompute, session=a.dvrk_session)
    arm, psi, record = recordings_arm(a.recordings, a.mjcf, a.limits_json)
    return run(arm, config(a), a.out, argv, recompute=a.recompute, psi=psi, arm_record=record)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
