"""The simulated drift test under its old script name, kept for one release: the same study and
options as ``sweeps/drift.py`` (:mod:`pkd_jax.studies.drift.study`).

    python sweeps/drift_study.py --out OUT [--quick] [--arm ideal|twin]
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.drift.study import DriftStudyConfig, run


def main(argv=None) -> dict:
    return study_main(DriftStudyConfig, run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
