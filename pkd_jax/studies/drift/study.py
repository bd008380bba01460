"""The simulated drift test (paper Tables I, II) as one study: training data as on the real
arms, the teacher and the trained members, each a resumable cell
(:func:`pkd_jax.experiment.store.run_cells`), then one jitted rollout of every controller at
every pose (:mod:`pkd_jax.studies.drift.rollout`) and the report.

    from pkd_jax.studies.drift import study
    results = study.run(study.DriftStudyConfig.quick(), "results/drift_quick")

Training data: the 4-points-per-joint grid (:func:`pkd_jax.core.sampling.grid_configurations`, 4^6
configurations) x 2 directions of noisy simulated holding torques (paper eq. 4-6,
``sim.NoiseLevels``) and a random validation set per seed; the teacher is the least-squares PTM
(eq. 20) perturbed to a set bias (``pkd_jax.teacher.bias.teacher_of_bias``); the learners are those of the
registry (:mod:`pkd_jax.experiment.learners`) with the simulated study's settings (``pkd_jax.experiment.protocols.SIM``).
"""
from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import sim
from pkd_jax.arms.dynamics import make_dynamics
from pkd_jax.arms.kinematics import tip_pose_fn
from pkd_jax.arms.mtm import MTM_DH, MTML_TO_SIM
from pkd_jax.core.sampling import grid_configurations, sample_q, sample_u, within
from pkd_jax.core.train import OBJECTIVES, config_record, hyper
from pkd_jax.core.types import Samples
from pkd_jax.deploy.export import export_model
from pkd_jax.deploy.numpy_model import load_model
from pkd_jax.deploy.settings import CONTROL_PERIOD, default_settings, with_limits
from pkd_jax.experiment.config import Opt, check_positive, require
from pkd_jax.experiment.learners import cell_spec, learner, train_grid
from pkd_jax.experiment.plots import bars_per_joint
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.protocols import SIM
from pkd_jax.experiment.results import choose_on_valid
from pkd_jax.experiment.runner import describe_timing, stack, train_many
from pkd_jax.experiment.store import (
    CellStore,
    atomic_write_csv,
    atomic_write_json,
    cell_commits,
    commit_comment,
    provenance,
    run_cells,
    side_files,
    write_table,
)
from pkd_jax.recordings.dfnn4gcc import DEFAULT_DATA_DIR, load_drift_points
from pkd_jax.studies.drift.controllers import exact_model, gravity_only, net_controller, ptm_controller
from pkd_jax.studies.drift.rollout import DriftConfig, DriftResult, random_drift_points, run_drift, summarise_drift
from pkd_jax.studies.sim_arms import ArmChoice, arm_inputs, setup
from pkd_jax.teacher.bias import avg_rrmse, teacher_of_bias
from pkd_jax.teacher.mlse4pol import PTMParams, identify, psi_mtm, sample_ptm

REVOLUTE = (True,) * 6
"""The simulated MTM's encoding (every joint revolute); an --mjcf arm has (True,) * arm.n."""
LEARNERS = ("LfS", "PKD")
"""The trained learners of the drift test (registry names); ``beyond`` adds :data:`BEYOND`."""
BEYOND = ("residual", "potential", "potential-PKD", "potential+free", "potential+free-PKD")
"""The learners ``beyond`` adds: the residual student and the physics-structured nets."""


class TrainSetup(NamedTuple):
    """What the trained cells depend on (the drift study's options of the same names)."""

    seed: int = 0
    seeds: int = 5                  # trained members per learner
    valid: int = 160                # random validation samples per seed
    dense: int = 15000              # noiseless samples to identify the PTM
    bias_set: int = 15000           # noiseless samples to set the teacher's bias on
    low_bias: float = 9.0           # teacher avg RRMSE, %
    T_p: int = 30000                # teacher samples T^p
    max_epochs: int = 2000
    beyond: bool = False            # also the residual student
    arm: str = "ideal"              # the simulated MTM (pkd_jax.arms.mtm.ARMS), or "mjcf" (an --mjcf arm)
    noise: object = None            # its measurement (sim.NoiseLevels); None: the ideal MTM's
    grid_per_joint: int = 4         # training grid: this many values per joint (the real arms' 4)
    arm_id: dict | None = None      # an --mjcf arm's identity (file, model digest, joints, basis)


def revolute_of(arm) -> tuple:
    """The encoding mask of a simulated arm: every hinge joint revolute (sin / cos, eq. 9-10)."""
    return (True,) * int(arm.n)


def make_data(arm, key, ts: TrainSetup, grid):
    """Noiseless ground truth of the grid (both directions) in one MJX call (8192 rows, one
    bucket), and of the validation, dense and bias sets in a second (:func:`pkd_jax.arms.sim.measure_sets`);
    then noise per seed on the same grid."""
    n_g = grid.shape[0]
    g32 = jnp.asarray(grid, jnp.float32)
    q_grid = jnp.concatenate([g32, g32])
    u_grid = jnp.concatenate([jnp.ones_like(g32), jnp.zeros_like(g32)])
    tau_grid = sim.measure_sets(arm, [(q_grid, u_grid)])[0].tau
    kv, kd, kt = jax.random.split(jax.random.fold_in(key, 1), 3)
    qs = [sample_q(jax.random.fold_in(kv, s), ts.valid, arm.limits) for s in range(ts.seeds)]
    n = int(arm.n)
    us = [sample_u(jax.random.fold_in(jax.random.fold_in(kv, s), 1), ts.valid, n) for s in range(ts.seeds)]
    qs += [sample_q(kd, ts.dense, arm.limits), sample_q(kt, ts.bias_set, arm.limits)]
    us += [sample_u(jax.random.fold_in(kd, 1), ts.dense, n), sample_u(jax.random.fold_in(kt, 1), ts.bias_set, n)]
    rest = sim.measure_sets(arm, list(zip(qs, us)))   # noiseless here; the noise per seed below
    q_rest, u_rest = jnp.concatenate(qs), jnp.concatenate(us)
    tau_rest = jnp.concatenate([r.tau for r in rest])
    noise = ts.noise or sim.NoiseLevels()
    ones = lambda m: jnp.ones((m,), jnp.float32)
    trains, valids = [], []
    for s in range(ts.seeds):
        k = jax.random.fold_in(jax.random.fold_in(key, 2), s)
        qn, tn = sim.add_noise(k, q_grid, tau_grid, noise.q_std, noise.tau_std)
        trains.append(Samples(qn, u_grid, tn, ones(2 * n_g)))
        sl = slice(s * ts.valid, (s + 1) * ts.valid)
        qn, tn = sim.add_noise(jax.random.fold_in(k, 1), q_rest[sl], tau_rest[sl], noise.q_std, noise.tau_std)
        valids.append(Samples(qn, u_rest[sl], tn, ones(ts.valid)))
    b0 = ts.seeds * ts.valid
    c0 = b0 + ts.dense
    dense = Samples(q_rest[b0:c0], u_rest[b0:c0], tau_rest[b0:c0], ones(ts.dense))
    bias_set = Samples(q_rest[c0:], u_rest[c0:], tau_rest[c0:], ones(ts.bias_set))
    return trains, valids, dense, bias_set


def theta_json(th: PTMParams) -> dict:
    """PTMParams as JSON lists (float64)."""
    return {k: np.asarray(v, np.float64).tolist() for k, v in th._asdict().items()}


def theta_from(d: dict) -> PTMParams:
    """PTMParams (float32) from :func:`theta_json`'s dict."""
    return PTMParams(*(jnp.asarray(d[k], jnp.float32) for k in PTMParams._fields))


def safe_limits(dense: Samples, margin: float = 0.1):
    """Safe torque limits of the simulated arm: the range of its noiseless holding torques on
    the dense set (random directions), widened by ``margin`` N*m (the dVRK json's limits are arm
    specific, so a real arm's would not fit the simulated one)."""
    tau = np.asarray(dense.tau, np.float64)
    return tau.min(0) - margin, tau.max(0) + margin


def stack_members(models):
    """(params, stats) of loaded model files, stacked along a new member axis."""
    params = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *[m.params for m in models])
    stats = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *[m.stats for m in models])
    return params, stats


def cell_configs(ts: TrainSetup, revolute: tuple = REVOLUTE):
    """(teacher cell config, {learner: (TrainConfig, hyper, grid)}, {learner: training cell config}).

    LfS and PKD (and with --beyond the potential nets) at the paper's setting (grid entry 0), the
    residual student (--beyond) over its whole grid: ``methods.cell_spec`` of the registry with the simulated study's profile
    ``pkd_jax.experiment.protocols.SIM``."""
    # the cells' stored key of the bias set is "test" (kept, so that the stored cells match)
    shared = {"seed": ts.seed, "seeds": ts.seeds, "valid": ts.valid, "dense": ts.dense, "test": ts.bias_set,
              "grid": f"{ts.grid_per_joint} per joint x 2 directions", "noise": (ts.noise or sim.NoiseLevels())._asdict(),
              **({} if ts.arm == "ideal" else {"arm": ts.arm}), **({} if ts.arm_id is None else {"arm_id": ts.arm_id})}
    t_conf = {**shared, "low_bias": ts.low_bias}
    names = LEARNERS + (BEYOND if ts.beyond else ())
    specs = {n: cell_spec(learner(n), SIM, revolute=revolute, max_epochs=ts.max_epochs, beyond=False) for n in names}
    confs = {n: {**t_conf, "T_p": ts.T_p, "cfg": config_record(c), "hyper": hp,
                 **({"residual": True, "grid": grid} if learner(n).residual else {})}
             for n, (c, hp, grid) in specs.items()}
    return t_conf, specs, confs


def teacher_cell(data, key, ts: TrainSetup, psi=psi_mtm) -> dict:
    """The least-squares PTM (gravity basis ``psi``, eq. 20) on the dense set, perturbed to
    ``--low-bias`` % avg RRMSE on the bias set (``--bias-set``), and the simulated arm's safe
    torque limits."""
    _, _, dense, test = data
    theta_best = identify(dense.q, dense.u, dense.tau, psi=psi)
    th, scale, got = teacher_of_bias(theta_best, ts.low_bias / 100, test, jax.random.fold_in(key, 3), iters=30,
                                     psi=psi)
    lo, hi = safe_limits(dense)
    best = 100 * avg_rrmse(theta_best, test, psi)
    progress(f"teacher: LSQ PTM {best:.1f} %, perturbed (scale {scale:.4f}) to {100 * got:.1f} % avg RRMSE")
    return {"theta": theta_json(th), "theta_lsq": theta_json(theta_best), "scale": scale, "avg_rrmse": 100 * got,
            "best_lsq_avg_rrmse": best, "safe_lower": lo.tolist(), "safe_upper": hi.tolist()}


def train_members(name: str, spec, theta: PTMParams, data, key, ts: TrainSetup, arm, psi=psi_mtm):
    """All seeds of one learner in one vmapped call: (TrainResult of the chosen runs, timing,
    grid choice per seed or None). A residual student is trained over its lambda grid on tau - PTM
    (teacher samples: zero targets) and per seed the schedule best on validation is kept
    (docs/beyond.md); the bias set is not used."""
    cfg, hp, grid = spec
    trains, valids, _, _ = data
    keys = jnp.stack([jax.random.fold_in(jax.random.fold_in(key, 4), s) for s in range(ts.seeds)])
    sys_s, val_s = stack(trains), stack(valids)
    ptm = None
    if OBJECTIVES[cfg.objective].teacher:   # the objective fits teacher samples
        ptm = jax.vmap(lambda k: sample_ptm(k, theta, ts.T_p, arm.limits, psi))(
            jnp.stack([jax.random.fold_in(jax.random.fold_in(key, 5), s) for s in range(ts.seeds)]))
    if len(grid) == 1:
        res, t = train_many(cfg, keys, hyper(**{**hp, **grid[0]}), sys_s, ptm, val_s, axes=(0, None, 0, 0, 0))
        return res, t, None
    _, verr, _, res, t = train_grid(cfg, hp, grid, keys, sys_s, val_s, {}, revolute_of(arm), ptm,
                                    residual_theta=theta if learner(name).residual else None, psi=psi)
    choice = choose_on_valid(verr)
    res = jax.tree.map(lambda x: x[np.arange(ts.seeds) * len(grid) + choice], res)
    return res, {**t, "grid_choice": choice.tolist()}, choice


def train_cell(name: str, spec, theta: PTMParams, data, key, ts: TrainSetup, arm, out: Path,
               psi=psi_mtm) -> dict:
    """Train one learner (:func:`train_members`) and export every member as a model file."""
    cfg, hp, grid = spec
    res, t, choice = train_members(name, spec, theta, data, key, ts, arm, psi)
    settings0, _ = default_settings(arm.n)
    files = []
    for s in range(ts.seeds):
        pick = lambda tree: jax.tree.map(lambda x: x[s], tree)
        extra = {} if choice is None else {"grid_entry": grid[int(choice[s])]}
        if learner(name).residual:
            extra["residual_of"] = "teacher PTM theta in OUT/cells (teacher), add PTM+- to the net's tau+-"
        f = export_model(out / "models" / f"{name}_seed{s}.npz", pick(res.params), pick(res.stats),
                         revolute_of(arm), arm.limits, settings0,
                         {"arm": "simulated MTM" if ts.arm_id is None else ts.arm_id, "method": name, "seed": s,
                          "cfg": cfg._asdict(), "hyper": hp,
                          **extra, "best_epoch": int(res.best_epoch[s]), "stop_epoch": int(res.stop_epoch[s])})
        files.append(str(f))
    progress(f"{name}: {describe_timing(t)}, epochs "
             f"{np.asarray(res.stop_epoch).tolist()}")
    return {"files": files, "side_files": side_files(out, files), "timing": t,
            "stop_epoch": np.asarray(res.stop_epoch).tolist(),
            "best_epoch": np.asarray(res.best_epoch).tolist()}


def train_all(store: CellStore, arm, key, ts: TrainSetup, out: Path, timing: dict,
              psi=psi_mtm, recompute: bool = False) -> tuple[dict, dict]:
    """The teacher (gravity basis ``psi``) and the trained members (cells ``teacher``,
    ``train_<learner>``), computed only where missing (the data are simulated only then).
    Returns (teacher cell, member cells)."""
    t_conf, specs, confs = cell_configs(ts, revolute_of(arm))

    @functools.cache
    def data():
        grid = grid_configurations(arm.limits, ts.grid_per_joint)
        progress(f"simulating the grid ({2 * len(grid)}), {ts.seeds} x {ts.valid} validation, {ts.dense} dense and "
                 f"{ts.bias_set} bias-set samples (two MJX calls)")
        t0 = time.time()
        d = make_data(arm, key, ts, grid)
        timing["data_s"] = time.time() - t0
        return d

    def compute(k):
        if k == "teacher":
            return teacher_cell(data(), key, ts, psi)
        n = k.removeprefix("train_")
        theta = theta_from(store.get("teacher", t_conf)["theta"])
        return train_cell(n, specs[n], theta, data(), key, ts, arm, out, psi)

    cells = [("teacher", t_conf)] + [(f"train_{n}", confs[n]) for n in specs]
    what = lambda k: ("teacher" if k == "teacher" else
                      f"{ts.seeds} seeds on the {2 * ts.grid_per_joint ** int(arm.n)}-point grid, one call")
    done = run_cells(store, cells, compute, what, recompute=recompute)
    return done["teacher"], {n: done[f"train_{n}"] for n in specs}


# ----------------------------------------------------------------------------- the whole study
QUICK = dict(points=4, real_points=1, seeds=1, max_epochs=120, T_p=3000, dense=1200, bias_set=600,
             physics_dt=0.002, settle=0.2)
"""The smoke-run preset (``DriftStudyConfig.quick()``)."""
DATA_DIR = DEFAULT_DATA_DIR
"""Where the real arms' drift-test poses are looked for by default: the shared data beside the checkout."""
PAPER_TABLE1 = {"note": "real MTMs, paper Table I: joint drift in deg averaged over 6 joints, mean +- std, MTM 1/2/3",
                "PTM": [[0.7, 2.4], [2.0, 2.9], [1.3, 0.5]], "LfS": [[6.1, 14.9], [5.5, 12.8], [6.9, 6.7]],
                "PKD": [[1.0, 5.7], [2.1, 5.2], [2.0, 7.2]]}
PLOTTED = ("PTM", "PTM_lsq", "LfS", "PKD", "residual", "residual-ensemble", "potential", "potential-PKD")


class DriftStudyConfig(NamedTuple):
    """One drift study: the arm and every setting, each default written here once (the options of
    ``sweeps/drift.py``, :mod:`pkd_jax.experiment.config`)."""

    arm: ArmChoice = ArmChoice(arm="ideal")   # the simulated arm (the ideal MTM by default)
    points: int = 400               # random test poses
    real_points: int | None = None  # real drift-test poses per arm (None: all)
    data_dir: str | None = DATA_DIR        # folder of <ARM>_<SN> folders with drift-test poses (None or absent: none)
    seeds: int = 5
    max_epochs: int = 2000
    T_p: int = 30000                # teacher samples T^p
    dense: int = 15000              # noiseless samples to identify the PTM (eq. 20)
    bias_set: int = 15000           # noiseless samples the teacher's bias is set on
    valid: int = 160
    low_bias: float = 9.0
    duration: float = 2.0           # controller-only phase, s
    physics_dt: float = 0.001
    approach: float = 0.3           # ready -> test pose move, s
    settle: float = 0.3             # hold at the test pose before the switch, s
    vel_limit: float = 1.0          # safety stop above this joint speed, rad/s
    offset_deg: float = 5.0         # ready pose offset per joint, deg
    env_batch: int | str | None = None   # None / "vmap": vmap every environment; an int: environments per lax.map chunk
    seed: int = 0
    beyond: bool = False
    grid_per_joint: int = 4
    preset: str = "default"         # "quick" from quick(); recorded only

    OPTIONS = {
        "points": Opt("random test poses"),
        "real_points": Opt("real drift-test poses per arm, all by default", type=int),
        "data_dir": Opt("folder of <ARM>_<SN> folders (skipped if absent)"),
        "seeds": Opt("trained members per method"),
        "max_epochs": Opt("epochs at most"),
        "T_p": Opt("T^p, the teacher samples", flags=("--teacher-samples",)),
        "dense": Opt("noiseless samples to identify the PTM"),
        "bias_set": Opt("noiseless samples to set the teacher's bias", flags=("--bias-set", "--test")),
        "valid": Opt("random validation samples per seed"),
        "low_bias": Opt("teacher avg RRMSE, %%"),
        "duration": Opt("controller-only phase, s"),
        "physics_dt": Opt("physics step, s"),
        "approach": Opt("ready -> test pose move, s"),
        "settle": Opt("hold at the test pose before the switch, s"),
        "vel_limit": Opt("safety stop above this joint speed, rad/s"),
        "offset_deg": Opt("ready pose offset per joint, deg"),
        "env_batch": Opt("'vmap' (default) or an int: environments per lax.map chunk"),
        "seed": Opt("master seed (data, noise, teacher, initialisation, poses)"),
        "beyond": Opt("also the seed ensembles of LfS and PKD, the residual student (PTM + net, PKD on the "
                      "residual), alone and as an ensemble, and the potential nets"),
        "grid_per_joint": Opt("values per joint of the training grid (the real arms' uniform/N4 has 4: 4^n "
                              "configurations x 2 directions)"),
    }

    @property
    def substeps(self) -> int:
        """Physics steps per 2 ms control period."""
        return int(round(0.002 / self.physics_dt))

    @classmethod
    def quick(cls, **kw) -> "DriftStudyConfig":
        """The smoke-run preset (:data:`QUICK`: 4 random + 1 real poses per arm, 1 seed, <= 120
        epochs, 500 Hz physics), other fields from ``kw``."""
        return cls(**{**QUICK, "preset": "quick", **kw})

    def validate(self) -> "DriftStudyConfig":
        """The checked config (``env_batch`` "vmap" -> None, a numeric string -> int; the arm
        checked, an MJCF file replacing the default named arm); ValueError naming the option."""
        check_positive(self, "points", "seeds", "max_epochs", "T_p", "dense", "bias_set", "valid", "grid_per_joint")
        require(self.real_points is None or self.real_points >= 0, f"--real-points must be >= 0, got {self.real_points}")
        sub = 0.002 / self.physics_dt if self.physics_dt > 0 else 0.0
        require(abs(sub - round(sub)) <= 1e-9 and round(sub) >= 1,
                f"--physics-dt must divide the 2 ms control period, got {self.physics_dt}")
        arm = self.arm
        if arm.mjcf is not None and arm.arm == DriftStudyConfig().arm.arm:   # --mjcf replaces the default arm
            arm = arm._replace(arm=None)
        eb = self.env_batch
        if eb == "vmap":
            eb = None
        elif isinstance(eb, str) and eb.isdigit():
            eb = int(eb)
        require(eb is None or (isinstance(eb, int) and not isinstance(eb, bool) and eb > 0),
                f"--env-batch must be 'vmap' or a positive integer, got {self.env_batch!r}")
        return self._replace(arm=arm.validate(), env_batch=eb)


# ------------------------------------------------------------------------------ drift test
def pose_sets(arm, key, a, mjcf: bool = False) -> tuple[dict, dict]:
    """({set: (ready poses, test poses)}, {set: counts}): the random poses and, if the data are
    there, the real arms' drift-test poses (MTML mirrored into the simulated right arm)."""
    sets = {"random": random_drift_points(jax.random.fold_in(key, 6), a.points, arm.limits, a.offset_deg)}
    data_dir = Path(a.data_dir) if a.data_dir is not None else None
    if not mjcf and a.data_dir is not None and a.real_points != 0 and data_dir.is_dir():   # the MTMs' poses fit the MTM only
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
    out = [ptm_controller(theta, "PTM"), ptm_controller(theta_from(teacher["theta_lsq"]), "PTM_lsq"),
           net_controller(*nets["LfS"], "LfS"), net_controller(*nets["PKD"], "PKD"),
           exact_model("exact model"), gravity_only("gravity only")]
    if beyond:
        out += [net_controller(*nets["LfS"], "LfS-ensemble", combine="mean"),
                net_controller(*nets["PKD"], "ensemble", combine="mean"),
                net_controller(*nets["residual"], "residual", base=theta),
                net_controller(*nets["residual"], "residual-ensemble", base=theta, combine="mean")]
        out += [net_controller(*nets[n], n) for n in BEYOND if n != "residual" and n in nets]
    return out


def rollout_cell(arm, ready, q_test, controllers, settings, dcfg, a, psi=psi_mtm, tip=MTM_DH, mjcf: bool = False) -> dict:
    """One jitted rollout of every controller at every pose, as a cell (lists, NaN -> None)."""
    e = sum(c.members for c in controllers) * len(q_test)
    progress(f"drift rollout: {len(q_test)} poses x {len(controllers)} controllers ({e} environments), "
             f"{a.duration} s at 500 Hz, physics {1 / a.physics_dt:.0f} Hz, one jitted call on {jax.default_backend()}")
    # an --mjcf arm's inertias are its file's (explicit inertials); the MTM's are placeholders for
    # statics, replaced by realistic ones (pkd_jax.arms.dynamics.dynamics_model)
    dyn = make_dynamics(arm, arm.mj_model) if mjcf else None
    res = run_drift(arm, ready, q_test, controllers, settings, dcfg, revolute=(True,) * arm.n,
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


def result_of(cell: dict) -> DriftResult:
    """The DriftResult (without positions) of a stored rollout cell."""
    arr = lambda f, dtype=None: {n: np.asarray(v, dtype) for n, v in cell[f].items()}
    return DriftResult(
        q0={}, q_end={}, drift_deg=arr("drift_deg"), tip_mm=arr("tip_mm"), tip_deg=arr("tip_deg"),
        unsafe=arr("unsafe", bool), vmax=arr("vmax"),
        t_stop={n: np.asarray([[np.nan if x is None else x for x in r] for r in v]) for n, v in cell["t_stop"].items()})


def gc_settings(teacher: dict, n: int = 6):
    """(GCSettings, fields taken from the dVRK defaults): the dVRK json defaults
    (:func:`pkd_jax.deploy.default_settings` for n joints) with the simulated arm's safe
    torque limits."""
    settings, defaulted = default_settings(n)
    settings = with_limits(settings, teacher["safe_lower"], teacher["safe_upper"])
    return settings, [f for f in defaulted if not f.startswith("safe_")]


# ----------------------------------------------------------------------------- the study
def train_setup(a: DriftStudyConfig, arm_name: str = "ideal", noise=None, arm_id: dict | None = None) -> TrainSetup:
    """What the trained cells of a study depend on: its config's training fields and the arm's
    name, measurement noise (None: the ideal MTM's) and, for an MJCF arm, its identity."""
    return TrainSetup(seed=a.seed, seeds=a.seeds, valid=a.valid, dense=a.dense, bias_set=a.bias_set, low_bias=a.low_bias,
                      T_p=a.T_p, max_epochs=a.max_epochs, beyond=a.beyond, arm=arm_name,
                      noise=noise, grid_per_joint=a.grid_per_joint, arm_id=arm_id)


def run(cfg: DriftStudyConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """The drift study of a Config (validated here): train (or reuse) the teacher and the
    members, run (or reuse) the rollout, report (:func:`report`); the results dict.
    ``run(DriftStudyConfig.quick(), "results/drift_quick")``; ``argv`` only for the provenance."""
    t_start = time.time()
    a = cfg.validate()
    out = Path(out)
    choice = a.arm._replace(seed=a.seed).resolved()   # the study's seed also sizes an MJCF arm's noise
    su = setup(choice)
    arm, psi = su.arm, su.psi
    if choice.mjcf is not None:
        arm_name, source, static, tip = "mjcf", str(choice.mjcf), {}, tip_pose_fn(arm)
        noise, arm_id, arm_info = su.noise, su.config_extra["arm"], su.results_extra["arm"]
    else:   # the ideal MTM's cells record no noise (its default)
        arm_name, source, tip, arm_id, arm_info = choice.arm, su.source, MTM_DH, None, None
        static = {} if choice.arm == "ideal" else {"static_factor": tuple(su.static_factor)}
        noise = None if choice.arm == "ideal" else su.noise
    inputs = arm_inputs(arm)
    store = CellStore(out, inputs)
    (out / "models").mkdir(parents=True, exist_ok=True)
    ts = train_setup(a, arm_name, noise, arm_id)
    key = jax.random.PRNGKey(a.seed)
    timing = {}
    teacher, trained = train_all(store, arm, key, ts, out, timing, psi, recompute)
    timing.update({f"train_{n}": c["timing"] for n, c in trained.items()})
    members = {n: [load_model(f) for f in c["files"]] for n, c in trained.items()}
    sets, set_info = pose_sets(arm, key, a, choice.mjcf is not None)
    ready = np.concatenate([r for r, _ in sets.values()])
    q_test = np.concatenate([q for _, q in sets.values()])
    bounds = np.cumsum([0] + [len(q) for _, q in sets.values()])
    settings, defaulted = gc_settings(teacher, arm.n)
    controllers = make_controllers(teacher, members, a.beyond)
    dcfg = DriftConfig(physics_dt=a.physics_dt, substeps=a.substeps, duration=a.duration,
                             approach_s=a.approach, settle_s=a.settle, vel_limit=a.vel_limit, **static)
    r_conf = {"train": cell_configs(ts, revolute_of(arm))[2], "teacher_scale": teacher["scale"], "drift": dcfg._asdict(),
              "sets": {k: v["points"] for k, v in set_info.items()}, "offset_deg": a.offset_deg,
              "settings": {k: np.asarray(v).tolist() for k, v in settings._asdict().items()}}
    if arm_id is not None:
        r_conf["arm_id"] = arm_id
    roll = lambda _: rollout_cell(arm, ready, q_test, controllers, settings, dcfg, a, psi, tip,
                                  choice.mjcf is not None)
    cell = run_cells(store, [("rollout", r_conf)], roll, recompute=recompute)["rollout"]
    timing["rollout"] = cell["timing"]
    res = result_of(cell)
    per_set = {}
    for i, k in enumerate(sets):
        m = np.zeros(len(q_test), bool)
        m[bounds[i]:bounds[i + 1]] = True
        per_set[k] = {c.name: summarise_drift(res, c.name, m) for c in controllers}
    timing["wall_s"] = time.time() - t_start
    results = {
        "controllers": per_set["random"],
        "real_points": {k: {"controllers": v, **set_info[k]} for k, v in per_set.items() if k != "random"},
        "sets": set_info,
        "teacher": {kk: teacher[kk] for kk in ("scale", "avg_rrmse", "best_lsq_avg_rrmse")},
        "settings": {"source": "dVRK json defaults (pkd_jax.deploy.controller.DVRK_DEFAULTS) for " + ", ".join(defaulted)
                     + "; safe torque limits from the simulated arm's torque range + 0.1 N*m",
                     "period_s": CONTROL_PERIOD, "dq_unit": "rad per control tick",
                     **{kk: np.asarray(v).round(8).tolist() for kk, v in settings._asdict().items()}},
        "training": {n: {"stop_epoch": c["stop_epoch"]} for n, c in trained.items()},
        "paper_table1": PAPER_TABLE1,
        "timing": timing,
        **({} if arm_info is None else {"arm": arm_info}),
        "config": {"arm": arm_name, "arm_source": source,
                   "points": a.points, "real_points": a.real_points, "seeds": a.seeds, "max_epochs": a.max_epochs,
                   "T_p": a.T_p, "drift": dcfg._asdict(), "offset_deg": a.offset_deg,
                   "quick": a.preset == "quick", "beyond": a.beyond, "device": str(jax.devices()[0]),
                   **{n: {"cfg": spec[0]._asdict(), "hyper": spec[1]} for n, spec in cell_configs(ts, revolute_of(arm))[1].items()
                      if n in LEARNERS}},
        "cell_commits": cell_commits({"rollout": cell, **{f"train_{n}": c for n, c in trained.items()}, "teacher": teacher}),
        "provenance": provenance(argv, inputs),
    }
    report(results, out)
    return results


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



__all__ = ["BEYOND", "DATA_DIR", "DriftStudyConfig", "LEARNERS", "QUICK", "TrainSetup", "cell_configs", "gc_settings",
           "make_controllers", "make_data", "pose_sets", "report", "result_of", "revolute_of", "rollout_cell",
           "run", "safe_limits", "stack_members", "teacher_cell", "theta_from", "theta_json", "train_all", "train_cell",
           "train_members", "train_setup"]
