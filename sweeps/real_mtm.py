"""The real-arm offline study under the script's former name, kept for one release: the same
options and the same study as ``sweeps/real_arm.py`` (use that name; :mod:`pkd_jax.studies.real_arm`).

    python sweeps/real_mtm.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --out results/real/MTML_34863
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies import real_arm


def main(argv=None) -> dict:
    return study_main(real_arm.RealConfig, real_arm.run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
