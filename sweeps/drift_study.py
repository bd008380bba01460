"""Simulated drift test (paper Tables I, II): how still the simulated MTM stays under
feed-forward gravity compensation (eq. 21-23) with the PTM, LfS and PKD models.

    python sweeps/drift_study.py --out OUT [--quick] [--arm ideal|twin]
    python sweeps/drift_study.py --mjcf my_arm.xml --out OUT [--quick]

``--arm`` picks the simulated MTM (``pkd_jax.arms.mtm.ARMS``; default ``ideal``, every result before
issue 15): its holding torques, its measurement noise and, for the twin, its per-joint static
friction factor (``pkd_jax.arms.twin``).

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
import time
from pathlib import Path

import jax
import numpy as np

from pkd_jax.deploy import controller
from pkd_jax.studies.drift import rollout as drift
from pkd_jax.studies.drift import study as driftstudy
from pkd_jax.arms import registry, sim
from pkd_jax.studies.drift import controllers as dc
from pkd_jax.experiment.cli import run_cli
from pkd_jax.recordings.dfnn4gcc import load_drift_points
from pkd_jax.deploy.export import load_model
from pkd_jax.studies.drift.study import LEARNERS, stack_members, theta_from
from pkd_jax.arms.dynamics import make_dynamics
from pkd_jax.arms.kinematics import tip_pose_fn
from pkd_jax.experiment.plots import bars_per_joint
from pkd_jax.arms.mtm import MTM_DH, MTML_TO_SIM
from pkd_jax.core.sampling import within
from pkd_jax.teacher.mlse4pol import psi_mtm
from pkd_jax.experiment.store import (CellStore, atomic_write_csv, atomic_write_json, commit_comment, progress, provenance,
                           run_cells, write_table)

sys.path.insert(0, str(Path(__file__).resolve().parent))
import data_efficiency as study  # noqa: E402  (the --mjcf options and arm of the data-efficiency study)

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dfnn4gcc"
QUICK = dict(points=4, real_points=1, seeds=1, max_epochs=120, teacher_samples=3000, dense=1200, test=600,
             physics_dt=0.002, settle=0.2)
PAPER_TABLE1 = {"note": "real MTMs, paper Table I: joint drift in deg averaged over 6 joints, mean +- std, MTM 1/2/3",
                "PTM": [[0.7, 2.4], [2.0, 2.9], [1.3, 0.5]], "LfS": [[6.1, 14.9], [5.5, 12.8], [6.9, 6.7]],
                "PKD": [[1.0, 5.7], [2.1, 5.2], [2.0, 7.2]]}
PLOTTED = ("PTM", "PTM_lsq", "LfS", "PKD", "residual", "residual-ensemble", "potential", "potential-PKD")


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
    ap.add_argument("--arm", default="ideal", help="simulated MTM: ideal (default) or twin (pkd_jax.arms.mtm.ARMS)")
    ap.add_argument("--beyond", action="store_true",
                    help="also the seed ensembles of LfS and PKD, the residual student (PTM + net, PKD on the "
                         "residual), alone and as an ensemble (issue 5), and the potential nets (issue 14)")
    ap.add_argument("--grid-per-joint", type=int, default=4,
                    help="values per joint of the training grid (default 4, the real arms' uniform/N4: 4^n "
                         "configurations x 2 directions)")
    study.add_mjcf_options(ap)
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
    a.substeps = int(round(sub))
    study.check_mjcf_options(ap, a)
    if a.mjcf is not None and a.arm != "ideal":
        ap.error(f"--arm {a.arm} and --mjcf exclude each other (--arm names a built-in simulated MTM)")
    a.noise = None   # the ideal MTM's; compute() sets the named or --mjcf arm's
    a.arm_id = None  # an --mjcf arm's identity (compute())
    if a.env_batch == "vmap":
        a.env_batch = None
    elif not (a.env_batch.isdigit() and int(a.env_batch) > 0):
        ap.error(f"--env-batch must be 'vmap' or a positive integer, got {a.env_batch!r}")
    else:
        a.env_batch = int(a.env_batch)
    return a


def setup(a) -> driftstudy.TrainSetup:
    """The trained cells' options of the command line."""
    return driftstudy.TrainSetup(**{f: getattr(a, f) for f in driftstudy.TrainSetup._fields})


def cell_configs(a, n: int = 6):
    """:func:`pkd_jax.studies.drift.study.cell_configs` of the command line's options (an arm of n joints)."""
    return driftstudy.cell_configs(setup(a), (True,) * n)


# ------------------------------------------------------------------------------ drift test
def pose_sets(arm, key, a) -> tuple[dict, dict]:
    """({set: (ready poses, test poses)}, {set: counts}): the random poses and, if the data are
    there, the real arms' drift-test poses (MTML mirrored into the simulated right arm)."""
    sets = {"random": drift.random_drift_points(jax.random.fold_in(key, 6), a.points, arm.limits, a.offset_deg)}
    data_dir = Path(a.data_dir)
    if a.mjcf is None and a.real_points != 0 and data_dir.is_dir():   # the MTMs' poses fit the MTM only
        for arm_dir in sorted(p for p in data_dir.iterdir() if p.is_dir()):
            try:
                rq, qq = load_drift_points(arm_dir)
            except (FileNotFoundError, ValueError) as e:
                progress(f"{arm_dir.name}: no drift points ({e})")
                continue
            if arm_dir.name.upper().startswith("MTML"):
                rq, qq = rq * MTML_TO_SIM, qq * MTML_TO_SIM
            k = len(qq) if a.real_points is None else min(a.real_points, len(qq))
            sets[arm_dir.name] = (rq[:k], qq[:k])
    info = {k: {"points": int(len(q)), "inside_sim_limits": int(within(q, arm.limits, 1e-9).sum()),
                "ready_inside_sim_limits": int(within(r, arm.limits, 1e-9).sum())} for k, (r, q) in sets.items()}
    return sets, info


def make_controllers(teacher: dict, members: dict, beyond: bool) -> list:
    """The controllers under test: PTM, PTM_lsq, LfS, PKD, exact model, gravity only (and with
    --beyond the seed ensembles, the residual student alone and as an ensemble, and the
    physics-structured nets of :data:`pkd_jax.studies.drift.study.BEYOND`, member by member)."""
    theta = theta_from(teacher["theta"])
    nets = {n: stack_members(m) for n, m in members.items()}
    out = [dc.ptm_controller(theta, "PTM"), dc.ptm_controller(theta_from(teacher["theta_lsq"]), "PTM_lsq"),
           dc.net_controller(*nets["LfS"], "LfS"), dc.net_controller(*nets["PKD"], "PKD"),
           dc.exact_model("exact model"), dc.gravity_only("gravity only")]
    if beyond:
        out += [dc.net_controller(*nets["LfS"], "LfS-ensemble", combine="mean"),
                dc.net_controller(*nets["PKD"], "ensemble", combine="mean"),
                dc.net_controller(*nets["residual"], "residual", base=theta),
                dc.net_controller(*nets["residual"], "residual-ensemble", base=theta, combine="mean")]
        out += [dc.net_controller(*nets[n], n) for n in driftstudy.BEYOND if n != "residual" and n in nets]
    return out


def rollout_cell(arm, ready, q_test, controllers, settings, dcfg, a, psi=psi_mtm, tip=MTM_DH) -> dict:
    """One jitted rollout of every controller at every pose, as a cell (lists, NaN -> None)."""
    e = sum(c.members for c in controllers) * len(q_test)
    progress(f"drift rollout: {len(q_test)} poses x {len(controllers)} controllers ({e} environments), "
             f"{a.duration} s at 500 Hz, physics {1 / a.physics_dt:.0f} Hz, one jitted call on {jax.default_backend()}")
    # an --mjcf arm's inertias are its file's (explicit inertials); the MTM's are placeholders for
    # statics, replaced by realistic ones (pkd_jax.arms.dynamics.dynamics_model)
    dyn = None if a.mjcf is None else make_dynamics(arm, arm.mj_model)
    res = drift.run_drift(arm, ready, q_test, controllers, settings, dcfg, revolute=(True,) * arm.n,
                          env_batch=a.env_batch, dh=tip, psi=psi, dyn=dyn)
    t = res.timing
    progress(f"rollout: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s ({t['us_per_env_step']:.0f} us per "
             f"environment and physics step)")
    cell = {"timing": res.timing,
            **{f: {n: np.asarray(getattr(res, f)[n]).round(6).tolist() for n in res.drift_deg}
               for f in ("drift_deg", "tip_mm", "tip_deg", "t_stop", "vmax")},
            "unsafe": {n: np.asarray(res.unsafe[n]).tolist() for n in res.drift_deg}}
    cell["t_stop"] = {n: [[None if np.isnan(x) else x for x in row] for row in v] for n, v in cell["t_stop"].items()}
    return cell


def result_of(cell: dict) -> drift.DriftResult:
    """The DriftResult (without positions) of a stored rollout cell."""
    arr = lambda f, dtype=None: {n: np.asarray(v, dtype) for n, v in cell[f].items()}  # noqa: E731
    return drift.DriftResult(
        q0={}, q_end={}, drift_deg=arr("drift_deg"), tip_mm=arr("tip_mm"), tip_deg=arr("tip_deg"),
        unsafe=arr("unsafe", bool), vmax=arr("vmax"),
        t_stop={n: np.asarray([[np.nan if x is None else x for x in r] for r in v]) for n, v in cell["t_stop"].items()})


def gc_settings(teacher: dict, n: int = 6):
    """(GCSettings, fields taken from the dVRK defaults): the dVRK json defaults
    (:func:`pkd_jax.deploy.controller.default_settings` for n joints) with the simulated arm's safe
    torque limits."""
    settings, defaulted = controller.default_settings(n)
    settings = controller.with_limits(settings, teacher["safe_lower"], teacher["safe_upper"])
    return settings, [f for f in defaulted if not f.startswith("safe_")]


# ----------------------------------------------------------------------------- the study
def compute(a, argv=None) -> dict:
    """Train (or reuse) the teacher and the members, run (or reuse) the rollout; the results dict."""
    t_start = time.time()
    out = Path(a.out)
    store = CellStore(out)
    (out / "models").mkdir(parents=True, exist_ok=True)
    arm_info, psi, tip = None, psi_mtm, MTM_DH
    if a.mjcf is not None:
        arm, psi, a.noise, a.arm_id, arm_info = study.mjcf_setup(a)
        a.arm, source, static = "mjcf", str(a.mjcf), {}
        tip = tip_pose_fn(arm)
    else:
        named = registry.load_named(a.arm)
        arm, source = named.arm, named.source
        static = {} if a.arm == "ideal" else {"static_factor": tuple(named.static_factor)}
        if a.arm != "ideal":
            a.noise = named.noise
    key = jax.random.PRNGKey(a.seed)
    timing = {}
    teacher, trained = driftstudy.train_all(store, arm, key, setup(a), out, timing, psi)
    timing.update({f"train_{n}": c["timing"] for n, c in trained.items()})
    members = {n: [load_model(f) for f in c["files"]] for n, c in trained.items()}
    sets, set_info = pose_sets(arm, key, a)
    ready = np.concatenate([r for r, _ in sets.values()])
    q_test = np.concatenate([q for _, q in sets.values()])
    bounds = np.cumsum([0] + [len(q) for _, q in sets.values()])
    settings, defaulted = gc_settings(teacher, arm.n)
    controllers = make_controllers(teacher, members, a.beyond)
    dcfg = drift.DriftConfig(physics_dt=a.physics_dt, substeps=a.substeps, duration=a.duration,
                             approach_s=a.approach, settle_s=a.settle, vel_limit=a.vel_limit, **static)
    r_conf = {"train": cell_configs(a, arm.n)[2], "teacher_scale": teacher["scale"], "drift": dcfg._asdict(),
              "sets": {k: v["points"] for k, v in set_info.items()}, "offset_deg": a.offset_deg,
              "settings": {k: np.asarray(v).tolist() for k, v in settings._asdict().items()}}
    if a.arm_id is not None:
        r_conf["arm_id"] = a.arm_id
    cell = run_cells(store, [("rollout", r_conf)],
                     lambda _: rollout_cell(arm, ready, q_test, controllers, settings, dcfg, a, psi, tip))["rollout"]
    timing["rollout"] = cell["timing"]
    res = result_of(cell)
    per_set = {}
    for i, k in enumerate(sets):
        m = np.zeros(len(q_test), bool)
        m[bounds[i]:bounds[i + 1]] = True
        per_set[k] = {c.name: drift.summarise_drift(res, c.name, m) for c in controllers}
    timing["wall_s"] = time.time() - t_start
    return {
        "controllers": per_set["random"],
        "real_points": {k: {"controllers": v, **set_info[k]} for k, v in per_set.items() if k != "random"},
        "sets": set_info,
        "teacher": {kk: teacher[kk] for kk in ("scale", "avg_rrmse", "best_lsq_avg_rrmse")},
        "settings": {"source": "dVRK json defaults (pkd_jax.deploy.controller.DVRK_DEFAULTS) for " + ", ".join(defaulted)
                     + "; safe torque limits from the simulated arm's torque range + 0.1 N*m",
                     "period_s": controller.CONTROL_PERIOD, "dq_unit": "rad per control tick",
                     **{kk: np.asarray(v).round(8).tolist() for kk, v in settings._asdict().items()}},
        "training": {n: {"stop_epoch": c["stop_epoch"]} for n, c in trained.items()},
        "paper_table1": PAPER_TABLE1,
        "timing": timing,
        **({} if arm_info is None else {"arm": arm_info}),
        "config": {"arm": a.arm, "arm_source": source,
                   "points": a.points, "real_points": a.real_points, "seeds": a.seeds, "max_epochs": a.max_epochs,
                   "T_p": a.teacher_samples, "drift": dcfg._asdict(), "offset_deg": a.offset_deg,
                   "quick": a.quick, "beyond": a.beyond, "device": str(jax.devices()[0]),
                   **{n: {"cfg": spec[0]._asdict(), "hyper": spec[1]} for n, spec in cell_configs(a, arm.n)[1].items()
                      if n in LEARNERS}},
        "provenance": provenance(argv),
    }


def report(results: dict, out: Path) -> None:
    """results.json, results.csv (the commit in its first line), one bar plot per pose set and
    the table (printed and saved as table.txt)."""
    out = Path(out)
    atomic_write_json(out / "results.json", results)
    duration = results["config"]["drift"]["duration"]
    per_set = {"random": results["controllers"], **{k: v["controllers"] for k, v in results["real_points"].items()}}
    n_j = len(next(iter(results["controllers"].values()))["joint_drift_deg_mean"])
    rows = [["set", "controller", "members", "points", "avg_deg_mean", "avg_deg_std", "tip_mm_mean", "tip_deg_mean",
             "unsafe_points"] + [f"J{j + 1}_deg_mean" for j in range(n_j)] + [f"J{j + 1}_deg_std" for j in range(n_j)]]
    lines = [f"drift after {duration} s (deg, mean +- std over members x poses; unsafe = safety stops)"]
    for k, tab in per_set.items():
        n_pts = results["sets"][k]["points"]
        lines.append(f"  {k} ({n_pts} poses)")
        for n, r in tab.items():
            rows.append([k, n, r["members"], r["points"], r["avg_deg_mean"], r["avg_deg_std"], r["tip_mm_mean"],
                         r["tip_deg_mean"], r["unsafe_points"], *r["joint_drift_deg_mean"], *r["joint_drift_deg_std"]])
            lines.append(f"    {n:>13}: avg {r['avg_deg_mean']:7.3f} +- {r['avg_deg_std']:7.3f}  tip {r['tip_mm_mean']:7.2f} mm "
                         f"{r['tip_deg_mean']:6.2f} deg  unsafe {r['unsafe_points']}/{r['points']}")
        table = {n: {"per_joint_mean": r["joint_drift_deg_mean"], "per_joint_std": r["joint_drift_deg_std"],
                     "avg_mean": r["avg_deg_mean"], "avg_std": r["avg_deg_std"]} for n, r in tab.items() if n in PLOTTED}
        bars_per_joint(table, f"simulated drift test, {k} poses ({n_pts}), {duration} s",
                       out / f"drift_{k}.png", ylabel="joint drift (deg)")
    atomic_write_csv(out / "results.csv", rows, commit_comment(results.get("provenance", {})))
    t, tm = results["timing"]["rollout"], results["timing"]
    lines.append(f"  rollout: compile {t['compile_s']:.1f} s, run {t['run_s']:.1f} s, {t['envs']} envs x "
                 f"{t['physics_steps']} steps on {t['backend']}; wall {tm['wall_s']:.0f} s")
    write_table(out, lines)


def main(argv=None) -> dict:
    a = parse(argv)
    results = compute(a, argv)
    report(results, Path(a.out))
    return results


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
