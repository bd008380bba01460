"""Plan the next K poses to record on a dVRK MTM (pkd_jax.experiment.pose_planning).

    python sweeps/plan_poses.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 --k 20 --out results/plan/MTML_34863
    python sweeps/plan_poses.py --arm-dir ../shared/data/dfnn4gcc/MTML_34863 \\
        --model ENSEMBLE.npz --out results/plan/MTML_34863_ens   # an export_ensemble file
    python sweeps/plan_poses.py --limits-json my_arm/real/dataCollection_config_customized.json --out results/plan/new

Limits from the arm folder's ``dataCollection_config_customized.json`` (or the one given);
the poses already recorded are the arm's training split ``uniform/N4``. With ``--model`` (an
exported ensemble, ``pkd_jax.deploy.export``) the candidates are scored by the members' spread
plus the gap to the teacher (the model's PTM base, else the arm's ``gc-*.json``), weighted per
joint by the calibrated scale (on the selection rows of the validation split) over the RMS
training torque; without a model, or with one member and no teacher, the plan is the
teacher-only D-optimal start. Writes OUT/plan.csv (degrees, visiting order), OUT/plan.png and
OUT/plan.json (settings, poses, calibration, timing, provenance).
"""
from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.deploy.numpy_model import load_model
from pkd_jax.experiment import pose_planning as pp
from pkd_jax.experiment.cli import UserError, run_cli
from pkd_jax.experiment.store import atomic_write_json, progress, provenance
from pkd_jax.experiment.uncertainty import GAP_WEIGHT, calibration_report, min_rows
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.recordings.splits import pick_splits, validation_roles
from pkd_jax.teacher.mlse4pol import PTMParams, from_dvrk_json, psi_mtm


def parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--arm-dir", help="an <ARM>_<SN> folder of the DFNN4GCC layout (limits, recorded poses uniform/N4)")
    src.add_argument("--limits-json", help="a dVRK dataCollection_config_customized.json (limits only, nothing recorded)")
    ap.add_argument("--k", type=int, default=20, help="poses to plan (default 20)")
    ap.add_argument("--model", default=None, help="an exported ensemble model file (.npz) whose members score the poses")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--pool", type=int, default=pp.N_POOL, help=f"candidate poses drawn inside the limits (default {pp.N_POOL})")
    ap.add_argument("--seed", type=int, default=0, help="seed of the candidate pool")
    ap.add_argument("--length-scale", type=float, default=pp.LENGTH_SCALE,
                    help=f"distance penalty length, range-normalised joint units (default {pp.LENGTH_SCALE})")
    ap.add_argument("--reduce", choices=("max", "mean"), default="max", help="spread over joints: worst joint or mean")
    ap.add_argument("--gap-weight", type=float, default=GAP_WEIGHT,
                    help=f"weight of the squared student-teacher gap (default {GAP_WEIGHT})")
    ap.add_argument("--level", type=float, default=0.9, help="coverage level of the calibration (default 0.9)")
    a = ap.parse_args(argv)
    if a.k < 1:
        ap.error(f"--k must be >= 1, got {a.k}")
    if a.pool < a.k:
        ap.error(f"--pool must be >= --k = {a.k}, got {a.pool}")
    if not a.length_scale > 0:
        ap.error(f"--length-scale must be > 0, got {a.length_scale}")
    if not a.gap_weight >= 0:
        ap.error(f"--gap-weight must be >= 0, got {a.gap_weight}")
    if not 0 < a.level < 1:
        ap.error(f"--level must be in (0, 1), got {a.level}")
    return a


def cpu_name() -> str:
    """The CPU model (``lscpu``'s model name, else platform.processor())."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return platform.processor() or "unknown"


def _ensemble(path: str, n: int, teacher):
    """(spread inputs, description) of a model file: member-axis params / stats, revolute,
    PTM base and its basis function, the teacher of the gap term."""
    m = load_model(path)
    if m.n != n:
        raise UserError(f"{path}: the model has {m.n} joints, the limits {n}")
    params, stats = m.params, m.stats
    if np.ndim(stats.mu_in) == 1:                     # a single-member file: no member axis
        params, stats = jax.tree.map(lambda x: np.asarray(x)[None], (params, stats))
    base, psi, gap = None, psi_mtm, "the arm's gc json" if teacher is not None else None
    if m.ptm is not None:
        base = PTMParams(*(jnp.asarray(m.ptm[f], jnp.float32) for f in ("theta_g", "theta_pos", "theta_neg")))
        psi_np = m.ptm["psi"]
        psi = lambda q: psi_np(q, jnp)
        teacher, gap = base, "the model's PTM base"
    return (params, stats, m.revolute, teacher, base, psi), {"members": m.members, "arch": m.arch,
                                                             "ptm_base": m.ptm is not None, "gap_teacher": gap}


def main(argv=None) -> dict:
    a = parse(argv)
    out = Path(a.out)
    recorded = recorded_u = teacher = arm = None
    if a.arm_dir:
        arm = load_arm_dir(a.arm_dir)
        limits, source = arm.limits, f"{arm.name}: {arm.limits_source}"
        train = arm.splits["uniform/N4"]
        recorded, recorded_u = np.asarray(train.q, np.float64), np.asarray(train.u, np.float64)
        teacher = from_dvrk_json(arm.gc_json) if arm.gc_json is not None else None
    else:
        limits, source = pp.limits_from_config(a.limits_json), str(a.limits_json)
    n = limits.lower.size
    info: dict = {"model": None}
    spread_fn, weight, calib = None, None, None
    if a.model:
        (params, stats, rev, gap_teacher, base, psi), info["model"] = _ensemble(a.model, n, teacher)
        info["model"]["path"] = str(a.model)
        if info["model"]["members"] < 2 and gap_teacher is None:
            progress(f"{a.model}: one member and no teacher give no spread; using the teacher-only D-optimal start")
        else:
            spread_fn = pp.ensemble_spread_fn(params, stats, rev, gap_teacher, base, a.gap_weight, psi)
            if arm is not None:
                calib, weight = _calibrate(arm, a, params, stats, rev, gap_teacher, base, psi)
    progress(f"limits from {source}; {0 if recorded is None else len(recorded)} poses recorded; "
             f"criterion {'ensemble spread' if spread_fn else 'teacher-only D-optimal'}")
    t0 = time.perf_counter()
    plan = pp.plan_poses(limits, a.k, spread_fn, recorded, recorded_u, n_pool=a.pool, seed=a.seed,
                         length_scale=a.length_scale, reduce=a.reduce, weight=weight)
    seconds = time.perf_counter() - t0
    cpu = cpu_name()
    out.mkdir(parents=True, exist_ok=True)
    pp.write_plan(out / "plan.csv", plan.q, plan.u)
    pp.plot_plan(out / "plan.png", recorded, plan.q, limits, f"{a.k} planned poses ({plan.criterion})")
    results = {
        "criterion": plan.criterion, "k": a.k, "limits_source": source,
        "limits_deg": {"lower": np.degrees(limits.lower).tolist(), "upper": np.degrees(limits.upper).tolist(),
                       "coupling": None if limits.coupling is None else [c + 1 for c in limits.coupling],
                       "coupling_range": [float(np.degrees(limits.coupling_lower)),
                                          float(np.degrees(limits.coupling_upper))]},
        "recorded": 0 if recorded is None else int(len(recorded)),
        "pool": plan.pool_size, "seed": a.seed, "length_scale": a.length_scale, "reduce": a.reduce,
        "gap_weight": a.gap_weight, "joint_weight": None if weight is None else weight.tolist(),
        "model": info["model"], "calibration": calib,
        "q_deg": np.degrees(plan.q).round(4).tolist(), "u": plan.u.astype(int).tolist(),
        "score": plan.score.tolist(), "log_det": plan.log_det.tolist(),
        "start_deg": np.degrees(plan.start).tolist(), "path_length_rad": plan.path_length,
        "planning_s": round(seconds, 3), "cpu": cpu, "provenance": provenance(argv),
    }
    atomic_write_json(out / "plan.json", results)
    print(f"planned {a.k} poses ({plan.criterion}, {plan.pool_size} candidates) in {seconds:.2f} s "
          f"(drawing the pool, scoring and JIT compilation included) on {cpu}; path "
          f"{np.degrees(plan.path_length):.0f} deg; wrote {out / 'plan.csv'}, plan.png, plan.json")
    return results


def _calibrate(arm, a, params, stats, rev, teacher, base, psi):
    """(calibration report, per-joint score weight scale / RMS training torque), the scale from
    the selection rows of the validation split (pkd_jax.recordings.splits); None, 1 / RMS
    where the arm has no validation split."""
    tau_train = np.asarray(arm.splits["uniform/N4"].tau, np.float64)
    rms = np.sqrt((tau_train ** 2).mean(0))
    try:
        valid_name, test_names = pick_splits(arm.splits)
    except ValueError:
        return None, 1.0 / rms
    _, sel = validation_roles(arm.splits[valid_name])
    n_sel, need = int(np.asarray(sel.mask).sum()), min_rows(a.level)
    if n_sel < need:
        progress(f"{valid_name}: {n_sel} selection rows, fewer than the {need} that level {a.level} needs; "
                 f"no calibration, the spread is weighted by 1 / RMS torque")
        return {"skipped": f"{n_sel} selection rows of {valid_name}, level {a.level} needs {need}"}, 1.0 / rms
    test = arm.splits[test_names[0]]

    q = np.concatenate([np.asarray(sel.q), np.asarray(test.q)])      # both splits in one call
    u = np.concatenate([np.asarray(sel.u), np.asarray(test.u)])
    p = pp.member_predictions(params, stats, rev, q, u, base, psi)
    t = None if teacher is None else pp.teacher_predictions(teacher, q, u, psi)
    cut = len(sel.q)
    rep = calibration_report(p[:, :cut], np.asarray(sel.tau, np.float64), p[:, cut:], np.asarray(test.tau, np.float64),
                             None if t is None else t[:cut], None if t is None else t[cut:], a.level, a.gap_weight,
                             mask_sel=np.asarray(sel.mask))
    rep.update(selection_split=f"{valid_name} (odd rows)", test_split=test_names[0])
    return rep, np.asarray(rep["scale"]) / rms


if __name__ == "__main__":
    sys.exit(run_cli(main, sys.argv[1:]))
