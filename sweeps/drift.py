"""Simulated drift test (paper Tables I, II): how still the simulated MTM stays under
feed-forward gravity compensation (eq. 21-23) with the PTM, LfS and PKD models
(:mod:`pkd_jax.studies.drift.study`, ``DriftStudyConfig``).

    python sweeps/drift.py --out OUT [--quick] [--arm ideal|twin]
    python sweeps/drift.py --mjcf my_arm.xml --out OUT [--quick]

``--arm`` picks the simulated arm (default ``ideal``; ``twin``: the MTM calibrated on the real
arms, with its measurement noise and per-joint static friction factor, ``pkd_jax.arms.twin``).
``--mjcf PATH`` (with ``--joints``, ``--limits``, ``--disturbance``, the ratios, ``--facts``,
``--basis`` as in ``sweeps/data_efficiency.py``): the same test on any MJCF of a serial hinge arm
(docs/any-arm.md): the teacher's basis from the model, noise 1e-3 of each joint's RMS torque, the
tip motion from the model's last body, the file's own inertias and armature in the dynamics, no
real poses, ``--grid-per-joint`` values per joint in the training grid.

1. Training data as on the real arms: the 4-points-per-joint grid (4^6 configurations, joint 3
   inside the joint 2 + 3 coupling limit) x 2 directions of noisy simulated holding torques, a
   160-sample random validation set per seed (like the arms' ``random/N160``);
2. teacher: the least-squares PTM (eq. 20) perturbed to ``--low-bias`` avg RRMSE on the bias set
   (``--bias-set`` samples); LfS and PKD (with ``--beyond`` also the residual student and the
   physics-structured nets of docs/physics-nets.md) with the simulation study's settings
   (``pkd_jax.experiment.protocols.SIM``), all seeds of a learner in one vmapped call; every member
   saved as a deployable model file (``OUT/models/*.npz``);
3. drift test: ``--points`` random test poses, each approached from a ready pose 5 deg away per
   joint, plus the real arms' drift-test poses (MTML mirrored into the simulated right arm), for
   PTM, PTM_lsq, LfS, PKD, "exact model" and "gravity only", all in ONE jitted rollout (500 Hz
   controller, ``--duration`` s);
4. ``OUT/results.json``, ``OUT/results.csv`` (the commit in its first line), ``OUT/drift_*.png``,
   ``OUT/table.txt``.

Finished work is kept in ``OUT/cells`` (teacher, trained members, the rollout); a killed run
resumes from there. See docs/drift.md.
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
