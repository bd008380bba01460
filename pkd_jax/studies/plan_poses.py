"""The next K poses to record on one arm (a dVRK MTM): the planner of ``sweeps/plan_poses.py``.

    from pkd_jax.studies import plan_poses as plan
    res = plan.run(plan.PlanConfig(arm_dir="../shared/data/dfnn4gcc/MTML_34863", k=20), "results/plan/MTML_34863")
    res = plan.run(plan.PlanConfig.quick(limits_json="dataCollection_config_customized.json"), "results/plan/new")

Limits from the arm folder's ``dataCollection_config_customized.json`` (or the one given); the
poses already recorded are the arm's training split ``uniform/N4``. ``model``: an exported
ensemble (:mod:`pkd_jax.deploy.export`) whose members score every candidate by their spread
plus the gap to the teacher (the model's PTM base, else the arm's ``gc-*.json``;
:func:`pkd_jax.experiment.pose_planning.ensemble_spread_fn`), each joint weighted by 1 / RMS of
that teacher's torque over the candidates (:func:`pkd_jax.experiment.pose_planning.torque_weight`),
and :func:`pkd_jax.experiment.pose_planning.plan_next` picks the batch: the planner and the
weight rule that the pose-efficiency study measures (:mod:`pkd_jax.studies.pose_efficiency`).
Without a teacher the spread is unweighted; without a model, or with one member and no teacher,
the plan is the teacher-only D-optimal start.

Where the arm has a validation split with enough selection rows, ``plan.json`` also holds the
calibration report of the ensemble's band at ``level``
(:func:`pkd_jax.experiment.uncertainty.calibration_report`): information on the model only, the
plan does not use it (a calibrated band was measured no better than a constant one).

Writes OUT/plan.csv (degrees, visiting order), OUT/plan.png and OUT/plan.json (settings, poses,
weights, calibration, timing and CPU, provenance).
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.deploy.numpy_model import load_model
from pkd_jax.experiment import pose_planning as pp
from pkd_jax.experiment.cli import UserError
from pkd_jax.experiment.config import Opt, check_positive, require
from pkd_jax.experiment.machine import cpu_name
from pkd_jax.experiment.store import atomic_write_json, progress, provenance
from pkd_jax.experiment.uncertainty import GAP_WEIGHT, calibration_report, min_rows
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.recordings.splits import pick_splits, validation_roles
from pkd_jax.teacher.mlse4pol import PTMParams, from_dvrk_json, psi_mtm

__all__ = ["Ensemble", "PlanConfig", "joint_weight_rule", "load_ensemble", "run"]


class PlanConfig(NamedTuple):
    """One plan: where the limits and the recorded poses come from (``arm_dir`` or
    ``limits_json``, exactly one), the model that scores the candidates and the planner's
    settings (the options of ``sweeps/plan_poses.py``, :mod:`pkd_jax.experiment.config`)."""

    arm_dir: str | None = None          # an <ARM>_<SN> folder: limits and the recorded uniform/N4
    limits_json: str | None = None      # a dVRK collection config: limits only, nothing recorded
    k: int = 20
    model: str | None = None            # an exported ensemble (.npz); None: the teacher-only D-optimal start
    pool: int = pp.N_POOL
    seed: int = 0
    length_scale: float = pp.LENGTH_SCALE
    reduce: str = "max"
    gap_weight: float = GAP_WEIGHT
    level: float = 0.9

    OPTIONS = {
        "arm_dir": Opt("an <ARM>_<SN> folder of the DFNN4GCC layout (limits, recorded poses uniform/N4)"),
        "limits_json": Opt("a dVRK dataCollection_config_customized.json (limits only, nothing recorded)"),
        "k": Opt("poses to plan"),
        "model": Opt("an exported ensemble model file (.npz) whose members score the poses"),
        "pool": Opt("candidate poses drawn inside the limits"),
        "seed": Opt("seed of the candidate pool"),
        "length_scale": Opt("distance penalty length, range-normalised joint units"),
        "reduce": Opt("spread over joints: worst joint or mean", choices=("max", "mean")),
        "gap_weight": Opt("weight of the squared student-teacher gap"),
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
        require(self.length_scale > 0, f"--length-scale must be > 0, got {self.length_scale}")
        require(self.gap_weight >= 0, f"--gap-weight must be >= 0, got {self.gap_weight}")
        require(0 < self.level < 1, f"--level must be in (0, 1), got {self.level}")
        require(self.reduce in ("max", "mean"), f"--reduce must be 'max' or 'mean', got {self.reduce!r}")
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


def joint_weight_rule(ens: Ensemble):
    """The per-joint weight rule of the spread, ``weight(q, u) -> (n,)``: 1 / RMS of the gap
    teacher's torque (:func:`pkd_jax.experiment.pose_planning.torque_weight`, the rule of the
    pose-efficiency study's planned policy); None (unweighted) without a teacher."""
    if ens.teacher is None:
        return None
    return lambda q, u: pp.torque_weight(ens.teacher, q, u, ens.psi)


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
    p = pp.member_predictions(ens.params, ens.stats, ens.revolute, q, u, ens.base, ens.psi)
    t = None if ens.teacher is None else pp.teacher_predictions(ens.teacher, q, u, ens.psi)
    cut = len(sel.q)
    rep = calibration_report(p[:, :cut], np.asarray(sel.tau, np.float64), p[:, cut:], np.asarray(test.tau, np.float64),
                             None if t is None else t[:cut], None if t is None else t[cut:], level, gap_weight,
                             mask_sel=np.asarray(sel.mask))
    rep.update(selection_split=f"{valid_name} (odd rows)", test_split=test_names[0],
               used="information only: the plan's joint weight is joint_weight_rule's, not this scale")
    return rep


def run(cfg: PlanConfig, out: str | Path, *, recompute: bool = False, argv=None) -> dict:
    """Plan ``cfg.k`` poses (the Config validated here) and write OUT/plan.csv, plan.png and
    plan.json. A plan has no cells: it is always computed (``recompute`` changes nothing);
    ``argv`` only for the provenance. Returns plan.json's dict."""
    cfg = cfg.validate()
    out = Path(out)
    recorded = recorded_u = arm_teacher = arm = None
    if cfg.arm_dir:
        arm = load_arm_dir(cfg.arm_dir)
        limits, source = arm.limits, f"{arm.name}: {arm.limits_source}"
        train = arm.splits["uniform/N4"]
        recorded, recorded_u = np.asarray(train.q, np.float64), np.asarray(train.u, np.float64)
        arm_teacher = from_dvrk_json(arm.gc_json) if arm.gc_json is not None else None
    else:
        limits, source = pp.limits_from_config(cfg.limits_json), str(cfg.limits_json)
    n = limits.lower.size
    model = spread_fn = weight = calib = None
    rule = "none: no ensemble"
    if cfg.model:
        ens = load_ensemble(cfg.model, n, arm_teacher)
        model = ens.info
        if ens.info["members"] < 2 and ens.teacher is None:
            progress(f"{cfg.model}: one member and no teacher give no spread; using the teacher-only D-optimal start")
        else:
            spread_fn = pp.ensemble_spread_fn(ens.params, ens.stats, ens.revolute, ens.teacher, ens.base,
                                              cfg.gap_weight, ens.psi)
            weight = joint_weight_rule(ens)
            rule = ("none: no teacher, the spread unweighted" if weight is None else
                    f"1 / RMS torque of the gap teacher ({ens.info['gap_teacher']}) over the candidates with u = 1 "
                    f"(pose_planning.torque_weight, the pose-efficiency study's rule)")
            if arm is not None:
                calib = _calibration(arm, ens, cfg.level, cfg.gap_weight)
    progress(f"limits from {source}; {0 if recorded is None else len(recorded)} poses recorded; "
             f"criterion {'ensemble spread' if spread_fn else 'teacher-only D-optimal'}; joint weight {rule}")
    t0 = time.perf_counter()
    cand = pp.candidate_pool(limits, cfg.pool, cfg.seed)
    plan = pp.plan_poses(limits, cfg.k, spread_fn, recorded, recorded_u, pool=cand, length_scale=cfg.length_scale,
                         reduce=cfg.reduce, weight=weight)
    seconds = time.perf_counter() - t0
    w = None if weight is None else weight(cand, np.ones_like(cand))
    cpu = cpu_name()
    out.mkdir(parents=True, exist_ok=True)
    pp.write_plan(out / "plan.csv", plan.q, plan.u)
    pp.plot_plan(out / "plan.png", recorded, plan.q, limits, f"{cfg.k} planned poses ({plan.criterion})")
    results = {
        "criterion": plan.criterion, "k": cfg.k, "limits_source": source,
        "limits_deg": {"lower": np.degrees(limits.lower).tolist(), "upper": np.degrees(limits.upper).tolist(),
                       "coupling": None if limits.coupling is None else [c + 1 for c in limits.coupling],
                       "coupling_range": [float(np.degrees(limits.coupling_lower)),
                                          float(np.degrees(limits.coupling_upper))]},
        "recorded": 0 if recorded is None else int(len(recorded)),
        "pool": plan.pool_size, "seed": cfg.seed, "length_scale": cfg.length_scale, "reduce": cfg.reduce,
        "gap_weight": cfg.gap_weight, "joint_weight": None if w is None else w.tolist(), "joint_weight_rule": rule,
        "model": model, "calibration": calib,
        "q_deg": np.degrees(plan.q).round(4).tolist(), "u": plan.u.astype(int).tolist(),
        "score": plan.score.tolist(), "log_det": plan.log_det.tolist(),
        "start_deg": np.degrees(plan.start).tolist(), "path_length_rad": plan.path_length,
        "planning_s": round(seconds, 3), "cpu": cpu, "config": cfg._asdict(), "provenance": provenance(argv),
    }
    atomic_write_json(out / "plan.json", results)
    print(f"planned {cfg.k} poses ({plan.criterion}, {plan.pool_size} candidates) in {seconds:.2f} s "
          f"(drawing the pool, scoring and JIT compilation included) on {cpu}; path "
          f"{np.degrees(plan.path_length):.0f} deg; wrote {out / 'plan.csv'}, plan.png, plan.json")
    return results
