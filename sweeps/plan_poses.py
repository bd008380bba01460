"""Plan the next K poses to record on a dVRK MTM (pkd_jax.studies.plan_poses).

    python sweeps/plan_poses.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --k 20 --out results/plan/MTML_34863
    python sweeps/plan_poses.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 \\
        --model ENSEMBLE.npz --out results/plan/MTML_34863_ens   # an export_ensemble file
    python sweeps/plan_poses.py --limits-json my_arm/real/dataCollection_config_customized.json --out results/plan/new

Give --arm-dir or --limits-json (one of them). Limits from the arm folder's
``dataCollection_config_customized.json`` (or the one given); the poses already recorded are
the arm's training split ``uniform/N4``. With ``--model`` (an exported ensemble,
``pkd_jax.deploy.export``) the members choose the poses by the integrated variance reduction
over uniform reference poses inside the limits, a quarter space-filling
(``pkd_jax.experiment.acquisition.next_rows``, the planner the pose-efficiency study measures);
``--k`` is then at most 128 (record, retrain, plan again). Without a model, or with one member,
every pose is space-filling. Each pose is approached through a waypoint a few degrees back
along its chosen directions; the CSV's u are the directions that path produces. The calibration
report (``--level``, on the selection rows of the validation split) is written as information;
the plan does not use it. Writes OUT/plan.csv (degrees, visiting order, approach waypoints),
OUT/plan.png and OUT/plan.json (settings, poses, gains, the path, the recording time at
``--seconds-per-pose``, calibration, timing, CPU, provenance).
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.plan_poses import PlanConfig, run


def main(argv=None) -> dict:
    """``--out``, ``--quick`` and PlanConfig's options (a plan has no cells: no ``--recompute``)."""
    return study_main(PlanConfig, run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
