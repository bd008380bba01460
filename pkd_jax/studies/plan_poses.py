"""The next K poses to record on one arm (a dVRK MTM): the planner of ``sweeps/plan_poses.py``.

    from pkd_jax.studies import plan_poses as plan
    res = plan.run(plan.PlanConfig(arm_dir="../shared/data/dfnn4gcc/MTML_34863", k=20), "results/plan/MTML_34863")
    res = plan.run(plan.PlanConfig.quick(limits_json="dataCollection_config_customized.json"), "results/plan/new")

Limits from the arm folder's ``dataCollection_config_customized.json`` (or the one given); the
poses already recorded are the arm's training split ``uniform/N4``. ``model``: an exported
ensemble (:mod:`pkd_jax.deploy.export`) whose members choose among the candidates by the
integrated variance reduction over a uniform reference sample inside the limits, a quarter of
the batch space-filling (:func:`pkd_jax.experiment.acquisition.next_rows`, the planner the
pose-efficiency study measures, :mod:`pkd_jax.studies.pose_efficiency`): joints weighted by 1 /
RMS of the teacher's torque (the model's PTM base, else the arm's ``gc-*.json``), the noise
the ensemble's residual on the early-stopping rows of the arm's validation split. The study
trains its members on bootstrap resamples of the rows; an exported ensemble's members differ
by their seeds, so their covariance is the narrower one. Without a model every pose is
space-filling: the candidate farthest from the recorded poses and those chosen. A model plans
at most :data:`pkd_jax.experiment.acquisition.MAX_BATCH` poses: record them, retrain, plan again.

The poses are visited in a short path from the home pose, each approached through a waypoint
a few degrees back along its chosen directions (:func:`pkd_jax.experiment.pose_planning.approach_path`);
the CSV's u are the directions that path produces.

Where the arm has a validation split with enough selection rows, ``plan.json`` also holds the
calibration report of the ensemble's band at ``level``
(:func:`pkd_jax.experiment.uncertainty.calibration_report`): information on the model only, the
plan does not use it (a calibrated band was measured no better than a constant one).

Writes OUT/plan.csv (degrees, visiting order, approach waypoints), OUT/plan.png and OUT/plan.json
(settings, poses, the acquisition's gains, the path, calibration, timing and CPU, provenance).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.deploy.numpy_model import load_model
from pkd_jax.experiment import pose_planning
from pkd_jax.experiment.acquisition import MAX_BATCH, next_rows
from pkd_jax.experiment.cli import UserError
from pkd_jax.experiment.config import Opt, check_positive, require
from pkd_jax.experiment.machine import cpu_name
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import atomic_write_json, provenance
from pkd_jax.experiment.uncertainty import GAP_WEIGHT, calibration_report, min_rows
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.recordings.dvrk_session import SECONDS_PER_POSE
from pkd_jax.recordings.splits import pick_splits, validation_roles
from pkd_jax.teacher.mlse4pol import PTMParams, from_dvrk_json, psi_mtm

__all__ = ["Ensemble", "PlanConfig", "load_ensemble", "run"]


class PlanConfig(NamedTuple):
    """One plan: where the limits and the recorded poses come from (``arm_dir`` or
    ``limits_json``, exactly one), the model that scores the candidates and the planner's
    settings (the options of ``sweeps/plan_poses.py``, :mod:`pkd_jax.experiment.config`)."""

    arm_dir: str | None = None          # an <ARM>_<SN> folder: limits and the recorded uniform/N4
    limits_json: str | None = None      # a dVRK collection config: limits only, nothing recorded
    k: int = 20
    model: str | None = None            # an exported ensemble (.npz); None: space-filling poses
    pool: int = pose_planning.N_POOL
    seed: int = 0
    gap_weight: float = GAP_WEIGHT      # the calibration report's band only
    level: float = 0.9
    seconds_per_pose: float = SECONDS_PER_POSE

    OPTIONS = {
        "arm_dir": Opt("an <ARM>_<SN> folder of the DFNN4GCC layout (limits, recorded poses uniform/N4)"),
        "limits_json": Opt("a dVRK dataCollection_config_customized.json (limits only, nothing recorded)"),
        "k": Opt("poses to plan"),
        "model": Opt("an exported ensemble model file (.npz) whose members score the poses"),
        "pool": Opt("candidate poses drawn inside the limits"),
        "seed": Opt("seed of the candidate pool and of the reference poses"),
        "gap_weight": Opt("weight of the squared student-teacher gap in the calibration report's band"),
        "seconds_per_pose": Opt("recording time per pose for plan.json's estimate (the dVRK tool's sessions: 0.96 s)"),
        "level": Opt("coverage level of the calibration report (information in plan.json; the plan does not use it)"),
    }

    @classmethod
    def quick(cls, **kw) -> "PlanConfig":
        """The smoke-run preset: 5 poses among 500 candidates."""
        return cls(**{**dict(k=5, pool=500), **kw})

    def validate(self) -> "PlanConfig":
        """The checked config (paths as strings); ValueError naming the option."""
        require(self.arm_dir is not None or self.limits_json is not None,
                "one of the arguments --arm-dir --limits-json is required")
        require(self.arm_dir is None or self.limits_json is None, "argument --limits-json: not allowed with argument --arm-dir")
        for f in ("k", "pool", "seed"):
            v = getattr(self, f)
            require(isinstance(v, (int, np.integer)) and not isinstance(v, bool), f"--{f} must be an integer, got {v!r}")
        check_positive(self, "k")
        require(self.pool >= self.k, f"--pool must be >= --k = {self.k}, got {self.pool}")
        require(self.model is None or self.k <= MAX_BATCH,
                f"--k must be at most {MAX_BATCH} with a --model (one trained ensemble plans one batch: record it, "
                f"retrain, plan again), got {self.k}")
        require(self.gap_weight >= 0, f"--gap-weight must be >= 0, got {self.gap_weight}")
        require(0 < self.level < 1, f"--level must be in (0, 1), got {self.level}")
        require(self.seconds_per_pose > 0, f"--seconds-per-pose must be > 0, got {self.seconds_per_pose}")
        path = lambda p: None if p is None else str(p)
        return self._replace(arm_dir=path(self.arm_dir), limits_json=path(self.limits_json), model=path(self.model),
                             k=int(self.k), pool=int(self.pool), seed=int(self.seed))


class Ensemble(NamedTuple):
    """An exported ensemble as the planner reads it (:func:`load_ensemble`)."""

    params: object              # member-axis parameters
    stats: object               # member-axis normalisation statistics
    revolute: tuple
    teacher: object             # PTMParams of the spread's gap term (the PTM base, else the arm's gc json) or None
    base: object                # a residual student's PTM base (added to every member) or None
    psi: object                 # the potential basis of base / teacher
    info: dict                  # members, arch, ptm_base, gap_teacher (for plan.json)


def load_ensemble(path: str, n: int, arm_teacher=None) -> Ensemble:
    """The exported ensemble ``path`` (a one-member file gets a member axis); its gap teacher is
    its PTM base where it has one (a residual ensemble), else ``arm_teacher`` (the arm's gc
    json, or None). UserError when its joints are not the limits' ``n``."""
    m = load_model(path)
    if m.n != n:
        raise UserError(f"{path}: the model has {m.n} joints, the limits {n}")
    params, stats = m.params, m.stats
    if np.ndim(stats.mu_in) == 1:                     # a single-member file: no member axis
        params, stats = jax.tree.map(lambda x: np.asarray(x)[None], (params, stats))
    base, psi, teacher = None, psi_mtm, arm_teacher
    gap = "the arm's gc json" if arm_teacher is not None else None
    if m.ptm is not None:
        base = PTMParams(*(jnp.asarray(m.ptm[f], jnp.float32) for f in ("theta_g", "theta_pos", "theta_neg")))
        psi_np = m.ptm["psi"]
        psi = lambda q: psi_np(q, jnp)
        teacher, gap = base, "the model's PTM base"
    info = {"members": m.members, "arch": m.arch, "ptm_base": m.ptm is not None, "gap_teacher": gap, "path": str(path)}
    return Ensemble(params, stats, m.revolute, teacher, base, psi, info)


def _calibration(arm, ens: Ensemble, level: float, gap_weight: float) -> dict | None:
    """The calibration report of the ensemble's band on the arm's validation split (scale from
    its selection rows, :func:`pkd_jax.recordings.splits.validation_roles`) and first test split;
    None without a validation split, {"skipped": why} with too few selection rows."""
    try:
        valid_name, test_names = pick_splits(arm.splits)
    except ValueError:
        return None
    _, sel = validation_roles(arm.splits[valid_name])
    n_sel, need = int(np.asarray(sel.mask).sum()), min_rows(level)
    if n_sel < need:
        progress(f"{valid_name}: {n_sel} selection rows, fewer than the {need} that level {level} needs; "
                 f"no calibration report")
        return {"skipped": f"{n_sel} selection rows of {valid_name}, level {level} needs {need}"}
    test = arm.splits[test_names[0]]
    q = np.concatenate([np.asarray(sel.q), np.asarray(test.q)])      # both splits in one call
    u = np.concatenate([np.asarray(sel.u), np.asarray(test.u)])
    p = pose_planning.member_predictions(ens.params, ens.stats, ens.revolute, q, u, ens.base, ens.psi)
    t = None if ens.teacher is None else pose_planning.teacher_predictions(ens.teacher, q, u, ens.psi)
    cut = len(sel.q)
    rep = calibration_report(p[:, :cut], np.asarray(sel.tau, np.float64), p[:, cut:], np.asarray(test.tau, np.float64),
                             None if t is None else t[:cut], None if t is None else t[cut:], level, gap_weight,
                             mask_sel=np.asarray(sel.mask))
    rep.update(selection_split=f"{valid_name} (odd rows)", test_split=test_names[0],
               used="information only: the plan's joint weight is joint_weight_rule's, not this scale")
    return rep


def _early_stopping_rows(arm):
    """The even rows of the arm's validation split (the rows the noise is measured on), or None."""
    try:
        valid_name, _ = pick_splits(arm.splits)
    except ValueError:
        return None
    return validation_roles(arm.splits[valid_name])[0]


def run(cfg: PlanConfig, out: str | Path, *, argv=None) -> dict:
    """Plan ``cfg.k`` poses (the Config validated here) and write OUT/plan.csv, plan.png and
    plan.json. A plan has no cells: it is always computed (no ``recompute``); ``argv`` only for
    the provenance. Returns plan.json's dict."""
    cfg = cfg.validate()
    out = Path(out)
    recorded = recorded_u = arm_teacher = arm = valid = None
    if cfg.arm_dir:
        arm = load_arm_dir(cfg.arm_dir)
        limits, source = arm.limits, f"{arm.name}: {arm.limits_source}"
        train = arm.splits["uniform/N4"]
        recorded, recorded_u = np.asarray(train.q, np.float64), np.asarray(train.u, np.float64)
        arm_teacher = from_dvrk_json(arm.gc_json) if arm.gc_json is not None else None
        valid = _early_stopping_rows(arm)
    else:
        limits, source = pose_planning.limits_from_config(cfg.limits_json), str(cfg.limits_json)
    n = limits.lower.size
    model = predict = ens = calib = None
    if cfg.model:
        ens = load_ensemble(cfg.model, n, arm_teacher)
        model = ens.info
        if ens.info["members"] < 2:
            progress(f"{cfg.model}: one member has no spread; planning space-filling poses")
        else:
            predict = lambda q, u: pose_planning.member_predictions(ens.params, ens.stats, ens.revolute, q, u, ens.base, ens.psi)
            if arm is not None:
                calib = _calibration(arm, ens, cfg.level, cfg.gap_weight)
    criterion = "integrated variance reduction" if predict else "space filling"
    progress(f"limits from {source}; {0 if recorded is None else len(recorded)} poses recorded; criterion {criterion}")
    t0 = time.perf_counter()
    cand = pose_planning.candidate_pool(limits, cfg.pool, cfg.seed)
    teacher = None if ens is None else ens.teacher
    acq = next_rows(predict, cand, cfg.k, limits, teacher=teacher, valid=valid if predict else None,
                    recorded=recorded, recorded_u=recorded_u, seed=cfg.seed, psi=None if ens is None else ens.psi)
    visit = pose_planning.approach_path(cand[acq.index], acq.u, limits)
    seconds = time.perf_counter() - t0
    cpu = cpu_name()
    out.mkdir(parents=True, exist_ok=True)
    pose_planning.write_pose_csv(out / "plan.csv", visit.q, visit.u, approach=visit.approach)
    pose_planning.plot_plan(out / "plan.png", recorded, visit.q, limits, f"{cfg.k} planned poses ({criterion})")
    o = visit.order
    results = {
        "criterion": criterion, "k": cfg.k, "limits_source": source,
        "limits_deg": {"lower": np.degrees(limits.lower).tolist(), "upper": np.degrees(limits.upper).tolist(),
                       "coupling": None if limits.coupling is None else [c + 1 for c in limits.coupling],
                       "coupling_range": [float(np.degrees(limits.coupling_lower)),
                                          float(np.degrees(limits.coupling_upper))]},
        "recorded": 0 if recorded is None else int(len(recorded)),
        "pool": int(len(cand)), "seed": cfg.seed, "model": model, "calibration": calib,
        "joint_weight": acq.weight.tolist(), "noise": acq.noise.tolist(),
        "joint_weight_rule": ("1 / RMS torque of the teacher over the reference poses" if teacher is not None and predict
                              else "1 / RMS of the ensemble mean over the reference poses" if predict else "none"),
        "q_deg": np.degrees(visit.q).round(4).tolist(), "u": visit.u.astype(int).tolist(),
        "u_chosen": acq.u[o].astype(int).tolist(), "approach_deg": np.degrees(visit.approach).round(4).tolist(),
        "kind": acq.kind[o].tolist(), "gain": acq.gain[o].tolist(),
        "integrated_variance": [float(acq.integrated_variance[0]), float(acq.integrated_variance[-1])],
        "start_deg": np.degrees(visit.start).tolist(), "path_length_rad": visit.path_length,
        "approach_extra_rad": visit.extra_travel,
        "recording_s": round(cfg.k * cfg.seconds_per_pose, 1), "seconds_per_pose": cfg.seconds_per_pose,
        "planning_s": round(seconds, 3), "cpu": cpu, "config": cfg._asdict(), "provenance": provenance(argv),
    }
    atomic_write_json(out / "plan.json", results)
    print(f"planned {cfg.k} poses ({criterion}, {len(cand)} candidates) in {seconds:.2f} s "
          f"(drawing the pool, scoring and JIT compilation included) on {cpu}; path "
          f"{np.degrees(visit.path_length):.0f} deg ({np.degrees(visit.extra_travel):.0f} deg of approach); about "
          f"{results['recording_s']:.0f} s to record at {cfg.seconds_per_pose} s a pose; wrote {out / 'plan.csv'}, "
          f"plan.png, plan.json")
    return results
