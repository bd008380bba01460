"""The simulated data-efficiency study (paper Sec. IV-B, Fig. 4): PTM vs LfS vs PKD.

    python sweeps/data_efficiency.py --out results/sim [--quick]              # the twin MTM
    python sweeps/data_efficiency.py --arm ideal --out results/sim_ideal      # the MTM as modelled
    python sweeps/data_efficiency.py --arm arm7 --out results/arm7            # the packaged 7-DOF arm
    python sweeps/data_efficiency.py --mjcf my_arm.xml --out results/my_arm [--quick]

On a simulated MTM (``pkd_jax/arms/models/mtm.xml``; ground truth from MJX; by default the twin,
whose direction part, non-repeatability and beyond-basis disturbance are calibrated on the real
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

import argparse
import sys

from pkd_jax.arms import sim
from pkd_jax.experiment.cli import add_run_options, check_run_options, run_cli
from pkd_jax.experiment.store import add_recompute_option
from pkd_jax.studies.data_efficiency import StudyConfig, run_study
from pkd_jax.studies.sim_arms import DEFAULT_ARM, NAMED, ArmChoice, add_mjcf_options, check_mjcf_options, setup

DEFAULT_SIZES = (10, 50, 100, 500, 1000, 5000)
QUICK = dict(seeds=2, sizes=(10, 100, 1000), teacher_samples=5000, max_epochs=300, test=2000, dense=5000)
MJCF_QUICK = {**QUICK, "test": 1000, "dense": 3000}
"""--quick with --mjcf or --arm arm7 (a 6-7 joint MJX arm costs more per row)."""

# settings: pkd_jax.experiment.protocols.SIM, learners: pkd_jax.experiment.learners
__all__ = ["main", "parse", "study_config"]


def parse(argv, quick: dict = QUICK, description: str = __doc__, mjcf: bool = False):
    """The study's command line; ``mjcf``: also ``--arm`` and the options of :func:`add_mjcf_options`."""
    QUICK = quick  # noqa: N806
    ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--quick", action="store_true",
                    help=f"smoke run: {QUICK['seeds']} seeds, T^s {QUICK['sizes']}, T^p {QUICK['teacher_samples']}, "
                         f"{QUICK['max_epochs']} epochs at most, {QUICK['test']} test and {QUICK['dense']} dense "
                         f"configurations" + (f" ({MJCF_QUICK['test']} and {MJCF_QUICK['dense']} with --mjcf)"
                                              if mjcf else ""))
    ap.add_argument("--seeds", type=int, default=None, help="seeds (default 10)")
    ap.add_argument("--sizes", type=int, nargs="+", default=None, help=f"T^s values (default {DEFAULT_SIZES})")
    ap.add_argument("--pool", type=int, default=None, help="samples drawn per seed (default: the largest T^s)")
    ap.add_argument("--teacher-samples", type=int, default=None, help="T^p (default 30000)")
    ap.add_argument("--max-epochs", type=int, default=None, help="default 2000")
    ap.add_argument("--test", type=int, default=None, help="noiseless test configurations (default 20000)")
    ap.add_argument("--dense", type=int, default=None, help="noiseless samples to identify the teacher (default 20000)")
    ap.add_argument("--valid-frac", type=float, default=0.2, help="validation size = max(valid-min, frac * T^s)")
    ap.add_argument("--valid-min", type=int, default=10)
    ap.add_argument("--low-bias", type=float, default=9.0, help="avg RRMSE (%%) of the strong teacher")
    ap.add_argument("--high-bias", type=float, default=50.0, help="avg RRMSE (%%) of the weak teacher")
    ap.add_argument("--no-noise", action="store_true", help="noiseless training and validation data")
    ap.add_argument("--seed", type=int, default=0, help="master seed")
    ap.add_argument("--beyond", action="store_true",
                    help="also PKD-val (lambda chosen on validation), seed ensembles and the residual student")
    ap.add_argument("--learners", nargs="+", default=(), metavar="NAME",
                    help="run only these learners of the registry (pkd_jax.experiment.learners.LEARNERS; default: all)")
    add_run_options(ap)
    add_recompute_option(ap)
    if mjcf:
        ap.add_argument("--arm", default=None, choices=NAMED,
                        help=f"the simulated arm (default {DEFAULT_ARM}): 'twin' (the MTM calibrated on the real arms, "
                             f"docs/twin.md), 'ideal' (the MTM as modelled, far easier) or 'arm7' (the packaged 7-DOF "
                             f"arm, docs/other-arm.md)")
        add_mjcf_options(ap)
    a = ap.parse_args(argv)
    q = a.quick
    if mjcf:
        a.arm_given = a.arm is not None
        a.arm = a.arm or DEFAULT_ARM
        if a.mjcf is not None or a.arm == "arm7":
            QUICK = MJCF_QUICK  # noqa: N806
    a.seeds = a.seeds if a.seeds is not None else (QUICK["seeds"] if q else 10)
    a.sizes = tuple(a.sizes) if a.sizes is not None else (QUICK["sizes"] if q else DEFAULT_SIZES)
    a.teacher_samples = a.teacher_samples if a.teacher_samples is not None else (QUICK["teacher_samples"] if q else 30000)
    a.max_epochs = a.max_epochs if a.max_epochs is not None else (QUICK["max_epochs"] if q else 2000)
    a.test = a.test if a.test is not None else (QUICK["test"] if q else 20000)
    a.dense = a.dense if a.dense is not None else (QUICK["dense"] if q else 20000)
    a.pool = a.pool if a.pool is not None else max(a.sizes)
    for name in ("seeds", "teacher_samples", "max_epochs", "test", "dense", "valid_min", "pool"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    check_run_options(ap, a)
    if min(a.sizes) < 1 or len(set(a.sizes)) != len(a.sizes):
        ap.error(f"--sizes must be distinct positive integers, got {a.sizes}")
    a.sizes = tuple(sorted(a.sizes))
    if max(a.sizes) > a.pool:
        ap.error(f"T^s = {max(a.sizes)} is larger than the pool of {a.pool} samples per seed (--pool)")
    if not 0 <= a.valid_frac <= 10:
        ap.error(f"--valid-frac must be in [0, 10], got {a.valid_frac}")
    if not 0 < a.low_bias < a.high_bias:
        ap.error(f"need 0 < --low-bias < --high-bias, got {a.low_bias}, {a.high_bias}")
    if mjcf:
        check_mjcf_options(ap, a)
    return a


def study_config(a, noise=sim.NoiseLevels()) -> StudyConfig:
    """The :class:`pkd_jax.studies.data_efficiency.StudyConfig` of parsed arguments (``noise`` unless --no-noise)."""
    return StudyConfig(seeds=a.seeds, sizes=a.sizes, T_p=a.teacher_samples, max_epochs=a.max_epochs, test=a.test,
                       dense=a.dense, pool=a.pool, valid_frac=a.valid_frac, valid_min=a.valid_min,
                       low_bias=a.low_bias, high_bias=a.high_bias, noise=None if a.no_noise else noise, seed=a.seed,
                       beyond=a.beyond, quick=a.quick, chunk=a.chunk or None, group=a.group,
                       teacher_batch=a.teacher_batch,
                       choose_tp=tuple(a.choose_tp), learners=tuple(a.learners))


def main(argv=None) -> dict:
    a = parse(argv, mjcf=True)
    if a.mjcf is not None and a.arm_given:
        raise ValueError(f"--arm {a.arm} and --mjcf exclude each other (--arm names a packaged simulated arm)")
    su = setup(ArmChoice(**{f: getattr(a, f) for f in ArmChoice._fields}))
    return run_study(su.arm, study_config(a, su.noise), a.out, psi=su.psi, label=su.label,
                     config_extra=su.config_extra or None, results_extra=su.results_extra or None,
                     recompute=a.recompute, argv=argv)


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
