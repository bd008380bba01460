"""The old name of ``sweeps/twin.py``, kept for one release: the twin MTM's calibration against
the real arms and the real-arm protocol replayed on the simulated arms, with the same options and
outputs (``python sweeps/twin.py --help``; :mod:`pkd_jax.studies.twin.study`).

    python sweeps/calibrate_sim.py --data ../shared/data/dfnn4gcc --out OUT [--quick]
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.twin.study import TwinConfig, run


def main(argv=None) -> dict:
    return study_main(TwinConfig, run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
