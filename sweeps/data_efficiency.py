"""The simulated data-efficiency study (paper Sec. IV-B, Fig. 4): PTM vs LfS vs PKD.

    python sweeps/data_efficiency.py --out results/sim [--quick]
    python sweeps/data_efficiency.py --mjcf my_arm.xml --out results/my_arm [--quick]

On the built-in simulated MTM (``pkd_jax/arms/mtm.xml``; ground truth from MJX, with a
cable/spring disturbance that couples joints and a friction-like direction-dependent part):

1. the best analytical teacher: the MLSE4POL PTM identified by least squares on dense
   noiseless ground truth; its error is the structural error of the physical model;
2. a low-bias and a high-bias teacher: that PTM with every parameter scaled by (1 + s z),
   z ~ N(0, 1) fixed, s found by bisection so that the teacher's avg RRMSE on the test set is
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
from pathlib import Path

import numpy as np

from pkd_jax.arms import registry, sim
from pkd_jax.experiment.cli import add_run_options, check_run_options, run_cli
from pkd_jax.arms.disturbance import DisturbanceRatios, generated_tendons, magnitude_lines, magnitudes, relative_noise
from pkd_jax.arms.mjcf import DISTURBANCES, PACKAGED, load_mjcf_arm, packaged_arm_facts
from pkd_jax.teacher.mjcf_basis import mjcf_potential_basis
from pkd_jax.arms.mjxutil import model_digest
from pkd_jax.teacher.dh_basis import dh_potential_basis
from pkd_jax.arms.mtm import ARMS
from pkd_jax.core.sampling import make_limits
from pkd_jax.studies.data_efficiency import StudyConfig, run_study
from pkd_jax.experiment.store import progress

DEFAULT_SIZES = (10, 50, 100, 500, 1000, 5000)
QUICK = dict(seeds=2, sizes=(10, 100, 1000), teacher_samples=5000, max_epochs=300, test=2000, dense=5000)
MJCF_QUICK = {**QUICK, "test": 1000, "dense": 3000}
"""--quick with --mjcf: the sizes of sweeps/other_arm.py (a 6-7 joint MJX arm costs more per row)."""

RATIO_OPTIONS = {"spring_ratio": "spring", "cable_ratio": "cable", "friction_ratio": "friction"}
# settings: pkd_jax.experiment.protocols.SIM, learners: pkd_jax.experiment.learners
__all__ = ["add_mjcf_options", "check_mjcf_options", "main", "mjcf_arm", "mjcf_setup", "parse", "run_mjcf",
           "study_config"]


def add_mjcf_options(ap) -> None:
    """The options of ``--mjcf`` (checked by :func:`check_mjcf_options`)."""
    g = ap.add_argument_group("any arm (docs/any-arm.md)")
    g.add_argument("--mjcf", type=Path, default=None, help="run on this MJCF file instead of the built-in MTM")
    g.add_argument("--joints", nargs="+", default=None, metavar="NAME",
                   help="the joints used, in column order (default every joint; others stay at qpos0)")
    g.add_argument("--limits", type=float, nargs="+", default=None, metavar="DEG",
                   help="2n numbers in degrees: the n lower limits, then the n upper limits (default the joint ranges)")
    g.add_argument("--disturbance", choices=DISTURBANCES, default=None,
                   help="generated (default): the file's springs / tendons plus springs, cables and friction sized "
                        "relative to the arm's gravity; file: only what the MJCF itself has (no friction); none: "
                        "pure gravity")
    d = DisturbanceRatios()
    what = {"spring": "RMS joint-spring torque", "cable": "RMS cable torque", "friction": "Coulomb friction level f0"}
    for opt, field in RATIO_OPTIONS.items():
        g.add_argument(f"--{opt.replace('_', '-')}", type=float, default=None,
                       help=f"with --disturbance generated: {what[field]} per joint / its scale "
                            f"max(g_rms, {d.floor} mean g_rms) (default {getattr(d, field)})")
    g.add_argument("--facts", choices=PACKAGED, default=None,
                   help="a packaged arm's joints, limits, friction and noise (its friction replaces the generated "
                        "one; none with --disturbance none), e.g. --mjcf pkd_jax/arms/arm7.xml --facts arm7")
    g.add_argument("--basis", choices=("model", "dh"), default="model",
                   help="teacher gravity basis: derived from the model (default) or the packaged DH table (--facts)")


def check_mjcf_options(ap, a) -> None:
    """``ap.error`` naming an --mjcf option that does not fit the others; sets a.disturbance."""
    given = [o for o in ("joints", "limits", "disturbance", "facts", *RATIO_OPTIONS) if getattr(a, o) is not None]
    if a.mjcf is None:
        if given or a.basis != "model":
            ap.error(f"--{(given or ['basis'])[0].replace('_', '-')} needs --mjcf")
        return
    a.disturbance = a.disturbance or "generated"
    ratios = [o for o in RATIO_OPTIONS if getattr(a, o) is not None]
    if ratios and a.disturbance != "generated":
        ap.error(f"--{ratios[0].replace('_', '-')} needs --disturbance generated")
    if a.facts and a.friction_ratio is not None:
        ap.error("--friction-ratio and --facts: the packaged arm's friction replaces the generated one")
    for o in ratios:
        if not getattr(a, o) >= 0:
            ap.error(f"--{o.replace('_', '-')} must be >= 0, got {getattr(a, o)}")
    if a.basis == "dh" and not a.facts:
        ap.error("--basis dh needs --facts (the DH table of a packaged arm)")
    if a.limits is not None and len(a.limits) % 2:
        ap.error(f"--limits takes 2n numbers (n lower, then n upper limits in degrees), got {len(a.limits)}")


def parse(argv, quick: dict = QUICK, description: str = __doc__, mjcf: bool = False):
    """The study's command line (shared with sweeps/other_arm.py, which passes its own --quick
    sizes); ``mjcf``: also the options of :func:`add_mjcf_options`."""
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
    if mjcf:
        ap.add_argument("--arm", default="ideal", choices=tuple(ARMS),
                        help="the built-in simulated MTM: 'ideal' (the original) or 'twin' (calibrated to the real "
                             "arms, docs/twin.md)")
        add_mjcf_options(ap)
    a = ap.parse_args(argv)
    q = a.quick
    if mjcf and a.mjcf is not None:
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


def mjcf_arm(a) -> tuple[sim.SimArm, DisturbanceRatios | None, object]:
    """(arm, the generated disturbance's ratios or None, packaged facts or None) of the parsed
    --mjcf options."""
    facts = packaged_arm_facts(a.facts) if a.facts else None
    ratios = None
    if a.disturbance == "generated":
        ratios = DisturbanceRatios()._replace(**{f: getattr(a, o) for o, f in RATIO_OPTIONS.items()
                                                 if getattr(a, o) is not None})
    limits = facts.limits if facts else None
    if a.limits is not None:
        n = len(a.limits) // 2
        limits = make_limits(a.limits[:n], a.limits[n:], degrees=True)
    friction = facts.friction if facts and a.disturbance != "none" else None
    joints = a.joints or (facts.joints if facts else None)
    arm = load_mjcf_arm(a.mjcf, limits=limits, friction=friction, joint_names=joints, disturbance=a.disturbance,
                        ratios=ratios)
    return arm, ratios, facts


def _limits_record(lim) -> dict:
    deg = lambda x: np.degrees(np.asarray(x, np.float64)).round(6).tolist()  # noqa: E731
    rec = {"lower_deg": deg(lim.lower), "upper_deg": deg(lim.upper)}
    if lim.coupling is not None:
        rec["coupling"] = {"joints": list(lim.coupling), "lower_deg": float(np.degrees(lim.coupling_lower)),
                           "upper_deg": float(np.degrees(lim.coupling_upper))}
    return rec


def mjcf_setup(a) -> tuple:
    """(arm, teacher basis psi, noise, identity record, results record) of the parsed --mjcf
    options: :func:`mjcf_arm`, its magnitudes (printed), the basis (the model's, or the packaged
    DH table's with ``--basis dh``) and the noise (the packaged arm's, or 1e-3 of each joint's RMS
    torque). Raises ValueError for a joint that carries no torque inside the limits."""
    arm, ratios, facts = mjcf_arm(a)
    mags = magnitudes(arm, seed=a.seed + 1)
    for line in magnitude_lines(mags):
        progress(f"{a.mjcf.name}: {line}")
    tau = np.asarray(mags["tau"])
    dead = [j for j, t in zip(arm.joint_names, tau) if not t > 1e-9 * tau.max()]
    if dead:
        raise ValueError(f"{a.mjcf.name}: joint {dead[0]!r} carries no torque inside the limits with --disturbance "
                         f"{a.disturbance} (a vertical axis?), so its RRMSE is undefined: leave it out with --joints "
                         f"or use --disturbance generated")
    psi = dh_potential_basis(facts.dh, independent=True) if a.basis == "dh" else mjcf_potential_basis(arm)
    noise = facts.noise if facts else relative_noise(mags["tau"])
    fr = {k: np.round(np.asarray(v, np.float64), 6).tolist() for k, v in arm.friction._asdict().items()}
    ident = {"file": a.mjcf.name, "model_sha256": model_digest(arm.mj_model), "joints": list(arm.joint_names),
             "limits": _limits_record(arm.limits), "friction": fr, "psi": list(psi.names)}
    info = {**ident, "path": str(a.mjcf), "disturbance": a.disturbance, "facts": a.facts, "basis": a.basis,
            "ratios": None if ratios is None else ratios._asdict(), "generated": generated_tendons(arm.mj_model),
            "n_gravity_params": len(psi.names), "magnitudes": mags}
    return arm, psi, noise, ident, info


def run_mjcf(a) -> dict:
    """The study on the arm of ``--mjcf`` (:func:`mjcf_setup`), its magnitudes in results.json."""
    arm, psi, noise, ident, info = mjcf_setup(a)
    return run_study(arm, study_config(a, noise), a.out, psi=psi, label=f"simulated {a.mjcf.stem}",
                     config_extra={"arm": ident}, results_extra={"arm": info})


def main(argv=None) -> dict:
    a = parse(argv, mjcf=True)
    if a.mjcf is not None:
        if a.arm != "ideal":
            raise ValueError(f"--arm {a.arm} and --mjcf exclude each other (--arm names a built-in simulated MTM)")
        return run_mjcf(a)
    if a.arm == "ideal":   # the built-in MTM as it always was (results reproducible)
        return run_study(sim.load_arm(), study_config(a), a.out)
    na = registry.load_named(a.arm)
    return run_study(na.arm, study_config(a, na.noise), a.out, label=f"simulated MTM ({a.arm})",
                     config_extra={"arm_name": a.arm}, results_extra={"arm": {"name": a.arm, "source": na.source}})


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
