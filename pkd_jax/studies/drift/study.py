"""The simulated drift test (paper Tables I, II) as one study: its Config and ``run``. Training
data as on the real arms, the teacher and the trained members, each a resumable cell
(:mod:`pkd_jax.studies.drift.training`), then one jitted rollout of every controller at every
pose (:mod:`pkd_jax.studies.drift.bench`, :mod:`pkd_jax.studies.drift.rollout`) and the report
(:mod:`pkd_jax.studies.drift.results`). The names of those modules are importable from here too.

    from pkd_jax.studies.drift import study
    results = study.run(study.DriftStudyConfig.quick(), "results/drift_quick")
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from pkd_jax.arms.kinematics import tip_pose_fn
from pkd_jax.arms.mtm import MTM_DH
from pkd_jax.deploy.numpy_model import load_model
from pkd_jax.deploy.settings import CONTROL_PERIOD
from pkd_jax.experiment.config import Opt, check_positive, require
from pkd_jax.experiment.store import CellStore, cell_commits, provenance, run_cells
from pkd_jax.recordings.dfnn4gcc import DEFAULT_DATA_DIR
from pkd_jax.studies.drift.bench import gc_settings, make_controllers, pose_sets, result_of, rollout_cell, stack_members
from pkd_jax.studies.drift.results import PAPER_TABLE1, report
from pkd_jax.studies.drift.rollout import DriftConfig, summarise_drift
from pkd_jax.studies.drift.training import (
    BEYOND,
    LEARNERS,
    TrainSetup,
    cell_configs,
    make_data,
    revolute_of,
    safe_limits,
    teacher_cell,
    theta_from,
    theta_json,
    train_all,
    train_cell,
    train_members,
)
from pkd_jax.studies.sim_arms import ArmChoice, arm_inputs, setup

# ----------------------------------------------------------------------------- the whole study
QUICK = dict(points=4, real_points=1, seeds=1, max_epochs=120, T_p=3000, dense=1200, bias_set=600,
             physics_dt=0.002, settle=0.2)
"""The smoke-run preset (``DriftStudyConfig.quick()``)."""
DATA_DIR = DEFAULT_DATA_DIR
"""Where the real arms' drift-test poses are looked for by default: the shared data beside the checkout."""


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





__all__ = ["BEYOND", "DATA_DIR", "DriftStudyConfig", "LEARNERS", "QUICK", "TrainSetup", "cell_configs", "gc_settings",
           "make_controllers", "make_data", "pose_sets", "report", "result_of", "revolute_of", "rollout_cell",
           "run", "safe_limits", "stack_members", "teacher_cell", "theta_from", "theta_json", "train_all", "train_cell",
           "train_members", "train_setup"]
