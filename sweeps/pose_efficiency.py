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

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.pose_efficiency import PoseConfig, run


def main(argv=None) -> dict:
    return study_main(PoseConfig, run, __doc__, argv, out_default="results/pose_efficiency")


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
