"""The bench of the simulated drift test (paper Tables I, II): the test poses (random ones and the
real arms'), the controllers under test, their gravity-compensation settings, and the rollout of
every controller at every pose as one cell (:mod:`pkd_jax.studies.drift.rollout`), read back as a
``DriftResult``."""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms.dynamics import make_dynamics
from pkd_jax.arms.mtm import MTM_DH, MTML_TO_SIM
from pkd_jax.core.sampling import within
from pkd_jax.deploy.settings import default_settings, with_limits
from pkd_jax.experiment.progress import progress
from pkd_jax.recordings.dfnn4gcc import load_drift_points
from pkd_jax.studies.drift.controllers import exact_model, gravity_only, net_controller, ptm_controller
from pkd_jax.studies.drift.rollout import DriftResult, random_drift_points, run_drift
from pkd_jax.studies.drift.training import BEYOND, theta_from
from pkd_jax.teacher.mlse4pol import psi_mtm


def stack_members(models):
    """(params, stats) of loaded model files, stacked along a new member axis."""
    params = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *[m.params for m in models])
    stats = jax.tree.map(lambda *x: jnp.stack([jnp.asarray(v, jnp.float32) for v in x]), *[m.stats for m in models])
    return params, stats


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
    physics-structured nets of :data:`pkd_jax.studies.drift.training.BEYOND`, member by member)."""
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
