"""Simulated drift test (paper Tables I, II): how still the simulated MTM stays under
feed-forward gravity compensation (eq. 21-23) with the PTM, LfS and PKD models.

    python sweeps/drift_study.py --out OUT [--quick] [--arm ideal|twin]
    python sweeps/drift_study.py --mjcf my_arm.xml --out OUT [--quick]

``--arm`` picks the simulated arm (default ``ideal``; ``twin``: the MTM calibrated on the real
arms, with its measurement noise and per-joint static friction factor, ``pkd_jax.arms.twin``).

``--mjcf PATH`` (and the other options of ``sweeps/data_efficiency.py --mjcf``: ``--joints``,
``--limits``, ``--disturbance``, the ratios, ``--facts``, ``--basis``): the same test on any MJCF of
a serial hinge arm (:func:`pkd_jax.arms.mjcf.load_mjcf_arm`, docs/any-arm.md): the teacher's gravity
basis from the model (:func:`pkd_jax.teacher.mjcf_basis.mjcf_potential_basis`), noise 1e-3 of each
joint's RMS torque, the tip motion from the model's last body (MuJoCo forward kinematics), the
file's own inertias and armature in the dynamics (the MTM's placeholder inertias are replaced by
realistic ones), no real poses (they are the MTMs'), and ``--grid-per-joint`` values per joint in the training grid
(default 4: 4^n configurations).

1. Training data as on the real arms: the 4-points-per-joint grid (4^6 = 4096 configurations,
   joint 3 spread inside the joint 2 + 3 coupling limit) x 2 directions (u all 1, u all 0) =
   8192 noisy holding torques of the simulated MTM (``sim.holding_torque``, ``sim.NoiseLevels``),
   a 160-sample random validation set (like the arms' ``random/N160``), per seed;
2. teacher: the least-squares PTM perturbed to the study's low bias (``teacher_of_bias``,
   9 % avg RRMSE); LfS and PKD (and with ``--beyond`` the residual student and the four
   physics-structured nets potential, potential-PKD, potential+free, potential+free-PKD of
   docs/physics-nets.md) with the simulation study's settings (the learner registry
   ``pkd_jax.experiment.learners`` with the profile ``pkd_jax.experiment.protocols.SIM``; LfS, PKD and the potential nets
   at the paper's setting, the residual student over its lambda grid, chosen per seed on
   validation), all seeds of a learner in one vmapped call; every member is saved as a
   deployable model file (``OUT/models/*.npz``, :mod:`pkd_jax.deploy.export`; the potential nets in
   format 3);
3. drift test (:mod:`pkd_jax.studies.drift.rollout`): ``--points`` random test poses inside the limits, each
   approached from a ready pose 5 deg away per joint, plus the real arms' drift-test poses
   (``dirftTest/.../testing_points.mat``; MTML poses mirrored into the simulated right arm),
   for the controllers PTM (the teacher), LfS, PKD, "exact model" (ground truth), "gravity only"
   and "PTM_lsq" (the unperturbed least-squares PTM), all in
   ONE jitted rollout (500 Hz controller, ``--duration`` s, no other input);
4. ``OUT/results.json`` (``controllers[name]`` for the random poses, ``real_points[arm]``
   for the real poses, ``provenance``), ``OUT/results.csv`` (the commit in its first line), bar
   plots ``OUT/drift_*.png``, ``OUT/table.txt``.

Finished work is kept in ``OUT/cells`` (teacher, trained members, the rollout); a killed run
resumes from there.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.store import add_recompute_option
from pkd_jax.studies.drift.study import QUICK, DriftStudyConfig, run
from pkd_jax.studies.sim_arms import NAMED, ArmChoice, add_mjcf_options, check_mjcf_options

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dfnn4gcc"


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--quick", action="store_true",
                    help=f"smoke run: {QUICK['points']} random + {QUICK['real_points']} real poses per arm, "
                         f"{QUICK['seeds']} seed, <= {QUICK['max_epochs']} epochs, 500 Hz physics")
    ap.add_argument("--points", type=int, default=None, help="random test poses (default 400)")
    ap.add_argument("--real-points", type=int, default=None, help="real drift-test poses per arm (default all)")
    ap.add_argument("--data-dir", default=str(DEFAULT_DATA), help="folder of <ARM>_<SN> folders (skipped if absent)")
    ap.add_argument("--seeds", type=int, default=None, help="trained members per method (default 5)")
    ap.add_argument("--max-epochs", type=int, default=None, help="default 2000")
    ap.add_argument("--teacher-samples", type=int, default=None, help="T^p (default 30000)")
    ap.add_argument("--dense", type=int, default=None, help="noiseless samples to identify the PTM (default 15000)")
    ap.add_argument("--test", type=int, default=None, help="noiseless samples to set the teacher's bias (default 15000)")
    ap.add_argument("--valid", type=int, default=160, help="random validation samples per seed")
    ap.add_argument("--low-bias", type=float, default=9.0, help="teacher avg RRMSE, %%")
    ap.add_argument("--duration", type=float, default=2.0, help="controller-only phase, s")
    ap.add_argument("--physics-dt", type=float, default=None, help="physics step, s (default 0.001; quick 0.002)")
    ap.add_argument("--approach", type=float, default=0.3, help="ready -> test pose move, s")
    ap.add_argument("--settle", type=float, default=None, help="hold at the test pose before the switch, s (default 0.3)")
    ap.add_argument("--vel-limit", type=float, default=1.0, help="safety stop above this joint speed, rad/s")
    ap.add_argument("--offset-deg", type=float, default=5.0, help="ready pose offset per joint, deg")
    ap.add_argument("--env-batch", default="vmap", help="'vmap' (default) or an int: environments per lax.map chunk")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--arm", default="ideal", choices=NAMED, help="simulated arm (default ideal)")
    ap.add_argument("--beyond", action="store_true",
                    help="also the seed ensembles of LfS and PKD, the residual student (PTM + net, PKD on the "
                         "residual), alone and as an ensemble, and the potential nets")
    ap.add_argument("--grid-per-joint", type=int, default=4,
                    help="values per joint of the training grid (default 4, the real arms' uniform/N4: 4^n "
                         "configurations x 2 directions)")
    add_mjcf_options(ap)
    add_recompute_option(ap)
    a = ap.parse_args(argv)
    q = a.quick

    def pick(name, full):
        v = getattr(a, name)
        return v if v is not None else (QUICK[name] if q else full)

    a.points = pick("points", 400)
    a.real_points = pick("real_points", None)
    a.seeds = pick("seeds", 5)
    a.max_epochs = pick("max_epochs", 2000)
    a.teacher_samples = pick("teacher_samples", 30000)
    a.dense = pick("dense", 15000)
    a.test = pick("test", 15000)
    a.physics_dt = pick("physics_dt", 0.001)
    a.settle = pick("settle", 0.3)
    for name in ("points", "seeds", "max_epochs", "teacher_samples", "dense", "test", "valid", "grid_per_joint"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1")
    if a.real_points is not None and a.real_points < 0:
        ap.error("--real-points must be >= 0")
    sub = 0.002 / a.physics_dt
    if abs(sub - round(sub)) > 1e-9 or round(sub) < 1:
        ap.error(f"--physics-dt must divide the 2 ms control period, got {a.physics_dt}")
    check_mjcf_options(ap, a)
    if a.mjcf is not None and a.arm != "ideal":
        ap.error(f"--arm {a.arm} and --mjcf exclude each other (--arm names a built-in simulated MTM)")
    if a.env_batch == "vmap":
        a.env_batch = None
    elif not (a.env_batch.isdigit() and int(a.env_batch) > 0):
        ap.error(f"--env-batch must be 'vmap' or a positive integer, got {a.env_batch!r}")
    else:
        a.env_batch = int(a.env_batch)
    return a


def config(a) -> DriftStudyConfig:
    """The study's config of parsed arguments."""
    choice = ArmChoice(**{f: getattr(a, f) for f in ArmChoice._fields})
    return DriftStudyConfig(**{f: getattr(a, f) for f in DriftStudyConfig._fields if f != "arm_choice"},
                            arm_choice=choice)


def main(argv=None) -> dict:
    a = parse(argv)
    return run(config(a), a.out, argv, recompute=a.recompute)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
