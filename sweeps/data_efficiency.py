"""The simulated data-efficiency study (paper Sec. IV-B, Fig. 4): PTM vs LfS vs PKD.

    python sweeps/data_efficiency.py --out results/sim [--quick]              # the twin MTM
    python sweeps/data_efficiency.py --arm ideal --out results/sim_ideal      # the MTM as modelled
    python sweeps/data_efficiency.py --arm arm7 --out results/arm7            # the packaged 7-DOF arm
    python sweeps/data_efficiency.py --mjcf my_arm.xml --out results/my_arm [--quick]

On a simulated MTM (``pkd_jax/arms/models/mtm.xml``; ground truth from MJX; by default the twin,
whose direction part, non-repeatability and outside-the-basis disturbance are calibrated on the real
arms, docs/twin.md; ``--arm ideal``: the MTM with its modelled cable/spring disturbance):

1. the best analytical teacher: the MLSE4POL PTM identified by least squares on dense
   noiseless ground truth; its error is the structural error of the physical model;
2. a low-bias and a high-bias teacher: that PTM with every parameter scaled by (1 + s z),
   z ~ N(0, 1) fixed, s found by bisection so that the teacher's avg RRMSE on the dense set is
   ``--low-bias`` / ``--high-bias`` (paper: about 9 % and 50 %);
3. for T^s in ``--sizes`` and ``--seeds`` seeds (a seed drives data sampling, noise, teacher
   samples and initialisation), LfS once and PKD per teacher; all seeds x T^s of one method
   and teacher are ONE jitted vmapped call (D_sys padded to the largest T^s with masks);
4. RRMSE on a noiseless test set; ``OUT/results.json``, ``OUT/results.csv``, one PNG per
   teacher (``OUT/data_efficiency_<teacher>.png``), learning curves.

Finished cells (one vmapped call each) are kept in ``OUT/cells/``; a rerun skips them.

``--mjcf PATH``: the same study on any MJCF of a serial hinge arm with explicit inertials
(meshes may be absent; :func:`pkd_jax.arms.mjcf.load_mjcf_arm`), with a disturbance generated
relative to its gravity (:mod:`pkd_jax.arms.disturbance`), the teacher's gravity basis derived from
the model (:func:`pkd_jax.teacher.mjcf_basis.mjcf_potential_basis`) and noise 1e-3 of each joint's RMS
torque; results.json also holds ``arm`` (file, joints, limits, disturbance, ratios, magnitudes).
See docs/any-arm.md.
"""
from __future__ import annotations

import sys

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.config import study_main
from pkd_jax.studies.data_efficiency import StudyConfig, run


def main(argv=None) -> dict:
    return study_main(StudyConfig, run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
