"""Dirty recordings: the real-arm study on corrupted copies of one arm, with the plausibility
checks' default exclusion and with the flagged rows kept, next to the clean arm.

    python sweeps/dirty_data.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/dirty
    python sweeps/dirty_data.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/dirty_quick --quick

The recipe and the study: :mod:`pkd_jax.studies.real_arm.dirty_data`.
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.real_arm.dirty_data import DirtyConfig, run


def main(argv=None) -> dict:
    return study_main(DirtyConfig, run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
