"""The real-arm offline study (paper Sec. IV-C, Fig. 5): PTM vs LfS vs PKD on one dVRK MTM.

    python sweeps/real_arm.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/real/MTML_34863 [--quick]
    python sweeps/real_arm.py --dvrk-session SESSION_DIR [--arm-dir ARM_DIR] --out OUT --export models --export-dvrk-json
    python sweeps/real_arm.py --recordings my_arm.csv --mjcf my_arm.xml --out results/my_arm

Trains every learner (all seeds in one vmapped call each) on ``uniform/N4``, early-stops on the
even rows of ``random/N160``, chooses the ``selected`` row on its odd rows and tests on
``random/N40`` and ``random/N400`` (an arm in the older layout uses the random splits it has:
MTMR_28002 validates on N10 and tests on N319). The PTM is the dVRK json one, or identified by
least squares on the training set where no json exists. ``--dvrk-session``: train on the recordings
the dVRK gravity-compensation tool made (its session folder), its json the teacher, early stopping
and selection on held-out sweeps of the session; ``--arm-dir`` then only tests (its random splits).
``--recordings``: any arm's recordings in the table format (docs/interchange.md), the teacher's basis
from ``--mjcf``. Also the normalisation ablation (paper Fig. 5b) for PKD. Finished cells are kept in
``OUT/cells``; a rerun skips them. The study itself: :mod:`pkd_jax.studies.real_arm`
(``real_arm.run(real_arm.RealConfig(arm_dir=...), out)`` from Python).
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.real_arm import RealConfig, run


def main(argv=None) -> dict:
    return study_main(RealConfig, run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
