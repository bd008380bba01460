"""Dirty recordings: the real-arm study on corrupted copies of one arm, with the plausibility
checks' default exclusion and with the flagged rows kept, next to the clean arm.

    python sweeps/dirty_data.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/dirty

The recipe and the study: :mod:`pkd_jax.studies.dirty_data`.
"""
from __future__ import annotations

import argparse
import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.studies.dirty_data import DirtyConfig, run

D = DirtyConfig()


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--arm-dir", required=True, help="an <ARM>_<SN> folder with the 8192-row uniform/N4 grid")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, default=D.seeds)
    ap.add_argument("--teacher-samples", type=int, default=D.T_p, help="T^p")
    ap.add_argument("--max-epochs", type=int, default=D.max_epochs)
    a = ap.parse_args(argv)
    if a.seeds < 1 or a.teacher_samples < 1 or a.max_epochs < 1:
        ap.error("--seeds, --teacher-samples and --max-epochs must be >= 1")
    return a


def main(argv=None) -> dict:
    a = parse(argv)
    return run(a.arm_dir, DirtyConfig(a.seeds, a.teacher_samples, a.max_epochs), a.out, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
