"""What a real-arm study hands to a robot: the ``selected`` row as a model file for the numpy
controller, and as the dVRK console's gc json chosen so that it cannot lose to the tool's json
(:mod:`pkd_jax.deploy.export_choice`), scored as the console applies it (:mod:`pkd_jax.deploy.console`)
over the MTM's whole travel.
"""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms.mtm import MTM_LIMITS, MTML_TO_SIM
from pkd_jax.core.files import read_json
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.sampling import sample_q
from pkd_jax.core.train import init_params
from pkd_jax.core.types import JointLimits, joint_mask, row_mask
from pkd_jax.deploy import console
from pkd_jax.deploy.dvrk_json import dvrk_json_name, fit_error, template_degrees, write_dvrk_json
from pkd_jax.deploy.export import export_ensemble
from pkd_jax.deploy.export_choice import choose_export, fall_back_outside, max_difference, safe_limits
from pkd_jax.deploy.numpy_model import load_model
from pkd_jax.experiment.intervals import bootstrap_difference, bootstrap_row, row_errors
from pkd_jax.experiment.progress import progress
from pkd_jax.experiment.store import (
    members_path,
)
from pkd_jax.recordings.dfnn4gcc import ArmData
from pkd_jax.studies.real_arm.bands import BAND_ROW, UNCERTAINTY_ROW
from pkd_jax.studies.real_arm.cells import COMBINED, Cell, fit_stats_template, load_members, row_source, runs_of
from pkd_jax.studies.real_arm.rest import controller_settings
from pkd_jax.studies.real_arm.sources import RealStudy
from pkd_jax.teacher.dvrk_tool_fit import json_vector
from pkd_jax.teacher.mlse4pol import from_dvrk_json, ptm_predict
from pkd_jax.teacher.mtm_basis import N_GRAVITY


def export_selected(st: RealStudy, cells: list[Cell], done: dict, out: Path, chosen: str, selection: dict,
                    uncertainty: dict | None = None) -> Path:
    """Write the ``selected`` row's model as ``<export>/<arm>_selected.npz``: a per-seed row as
    its seed best on the early-stopping rows, an ensemble row as all its members, a residual
    row with the PTM as its base, the PTM itself as a file whose nets are zero on the PTM, and the
    combination :data:`COMBINED` (the mean of the ``ensemble`` and ``residual-ensemble``
    predictions) as the members of both with half the PTM as the base: the mean over the 2 x
    seeds members plus PTM(theta / 2) is exactly that mean, eq. 20 being linear in theta.

    The :data:`BAND_ROW` row also carries the study's PTM as the gap teacher of its spread and,
    given the study's ``uncertainty`` (:func:`uncertainty`), the calibrated band's scale and
    level, so that :meth:`pkd_jax.deploy.numpy_model.NumpyModel.band` gives the band the study
    reports (where the teacher cannot go into the file, neither does the scale)."""
    arm = st.arm
    settings, defaulted = controller_settings(st)
    meta = {"arm": arm.name, "row": chosen, "reason": selection["rule"], "selection_scores": selection["scores"],
            "valid_split": st.valid_name, "controller_defaulted": defaulted, "ptm": st.ptm_info}
    path = Path(st.rc.export) / f"{arm.name}_selected.npz"
    src = None if chosen in ("PTM", COMBINED) else row_source(st, cells, chosen)
    needs_base = chosen in ("PTM", COMBINED) or (src is not None and src[0].learner.residual)
    if needs_base and st.basis is None:
        raise ValueError(f"{arm.name}: the selected row {chosen} needs its teacher in the model file, and the numpy "
                         f"predictor runs only the MTM's basis; this arm's teacher cannot be exported")
    if chosen == "PTM":   # one member whose nets are zero (its output 0 N m) on the PTM base
        cfg = next(c.spec[0] for c in cells if c.spec[0].net == "dual")
        zero = jax.tree.map(lambda x: np.zeros((1, *np.shape(x))), init_params(jax.random.PRNGKey(0), cfg))
        unit = jax.tree.map(lambda x: x[None], fit_stats_template(cfg))   # mu 0, sigma 1
        export_ensemble(path, zero, unit, st.revolute, arm.limits, settings,
                        {**meta, "method": "PTM", "note": "zero nets on the PTM base: the file is the teacher"},
                        base=st.theta)
    elif chosen == COMBINED:
        parts = []
        for row in ("ensemble", "residual-ensemble"):
            c, rk = row_source(st, cells, row)
            params, stats = load_members(members_path(out, c.key), c.spec[0])
            runs, _ = runs_of(rk, done[c.key]["valid_rrmse_runs"])
            parts.append((jax.tree.map(lambda x: np.asarray(x)[runs], (params, stats)), c.key, runs.tolist()))
        (p0, s0), (p1, s1) = parts[0][0], parts[1][0]
        both = jax.tree.map(lambda a, b: np.concatenate([a, b]), (p0, s0), (p1, s1))
        half = type(st.theta)(*(0.5 * np.asarray(t, np.float64) for t in st.theta))
        export_ensemble(path, both[0], both[1], st.revolute, arm.limits, settings,
                        {**meta, "method": chosen, "learners": [k for _, k, _ in parts],
                         "runs": [r for _, _, r in parts], "members": int(sum(len(r) for _, _, r in parts)),
                         "note": "the members of ensemble and residual-ensemble on half the PTM as the base"},
                        base=half)
    else:
        c, rk = src
        params, stats = load_members(members_path(out, c.key), c.spec[0])
        runs, ens = runs_of(rk, done[c.key]["valid_rrmse_runs"])
        if not ens:   # a per-seed row: its seed best on the early-stopping rows
            v = np.asarray(done[c.key]["valid_rrmse_runs"]).reshape(-1)
            runs = runs[[int(np.argmin(v[runs]))]]
        sel = lambda t: jax.tree.map(lambda x: np.asarray(x)[runs], t)  # noqa: E731
        spread = {}
        if chosen == BAND_ROW and st.basis is not None:
            spread["teacher"] = st.theta
            meta["spread"] = {"members": UNCERTAINTY_ROW, "gap_teacher": "the study's PTM"}
            if uncertainty is not None and "scale" in uncertainty:
                spread.update(band_scale=uncertainty["scale"], band_level=uncertainty["level"])
                meta["spread"]["band"] = "scaled on the selection rows (calibration_report)"
        export_ensemble(path, sel(params), sel(stats), st.revolute, arm.limits, settings,
                        {**meta, "method": chosen, "learner": c.key, "members": len(runs),
                         "runs": runs.tolist(), "hyper": c.spec[1], "grid": c.spec[2]},
                        base=st.theta if c.learner.residual else None, **spread)
    progress(f"exported the selected row {chosen} to {path} (controller settings defaulted: {defaulted or 'none'})")
    return path


def console_limits(arm: ArmData) -> JointLimits:
    """The travel over which the dVRK console evaluates the json: the MTM's joint ranges and its
    joint 2 + joint 3 coupling (:data:`pkd_jax.arms.mtm.MTM_LIMITS`, a right arm; an MTML's
    mirrored, joints 1, 4, 6; the coupling's joints are not mirrored), each widened to the arm's
    own collection box (and its coupling limit) where that reaches further."""
    lo, hi = np.asarray(MTM_LIMITS.lower, np.float64), np.asarray(MTM_LIMITS.upper, np.float64)
    if arm.name.upper().startswith("MTML"):
        lo, hi = np.where(MTML_TO_SIM < 0, -hi, lo), np.where(MTML_TO_SIM < 0, -lo, hi)
    box = arm.limits
    c_lo, c_hi = MTM_LIMITS.coupling_lower, MTM_LIMITS.coupling_upper
    if box.coupling is not None and tuple(box.coupling) == tuple(MTM_LIMITS.coupling):
        c_lo, c_hi = min(c_lo, box.coupling_lower), max(c_hi, box.coupling_upper)
    return JointLimits(np.minimum(lo, box.lower), np.maximum(hi, box.upper), MTM_LIMITS.coupling, float(c_lo),
                       float(c_hi))


def outside_box(limits: JointLimits, q) -> np.ndarray:
    """Rows of ``q`` (N, n) outside ``limits`` (e.g. the collection box): a joint outside its
    range, or the coupled joints' sum (joint 2 + joint 3 of an MTM) outside the coupling limit."""
    q = np.asarray(q, np.float64)
    out = np.any((q < np.asarray(limits.lower) - 1e-9) | (q > np.asarray(limits.upper) + 1e-9), axis=1)
    if limits.coupling is not None:
        i, j = limits.coupling
        t = q[:, i] + q[:, j]
        out |= (t < limits.coupling_lower - 1e-9) | (t > limits.coupling_upper + 1e-9)
    return out


CONSOLE_TRAVEL_POSES = 20000
"""Poses drawn over the console's travel (:func:`console_limits`) to find where an export departs
from the tool's json outside the recorded box."""


def _per_joint_fraction(flags: np.ndarray, mask: np.ndarray) -> list:
    """Per joint the fraction of weighted entries (mask (N,) or (N, n)) where ``flags`` (N, n) holds."""
    w = np.broadcast_to(joint_mask(np.asarray(mask, np.float64), 2), flags.shape) > 0
    return [round(float(v), 4) for v in (flags & w).sum(0) / np.maximum(w.sum(0), 1)]


def console_scores(s, tool, exported, model_both, draws: int) -> dict:
    """One test split ``s`` in the console's terms (:data:`pkd_jax.deploy.console.MODES`): per mode
    the avg RRMSE (%) of the tool's json (its :class:`~pkd_jax.deploy.console.Console` ``tool``),
    the exported json (``exported``) and the selected model (``model_both`` = its (tau+, tau-) at
    the split's poses, through the exported json's blend and limits: at rest its eq. 23 with
    xi = 0; also clamped by the tool's limits, ``selected_model_tool_limits``), the paired 95 %
    intervals of exported - tool and selected - tool (both ways of clamping), and per joint the
    fraction of entries each json's clamp changes; also the fraction of the measured torques
    outside each json's safe limits."""
    q, u, tau, mask = (np.asarray(x, np.float64) for x in (s.q, s.u, s.tau, s.mask))
    dirs = {"tool": console.directions(tool, q), "exported": console.directions(exported, q), "model": model_both,
            "model_tool_limits": model_both}
    cons = {"tool": tool, "exported": exported, "model": exported, "model_tool_limits": tool}
    out = {}
    for mode in console.MODES:
        pred = {k: console.mode_output(cons[k], mode, *dirs[k], u) for k in dirs}
        raw = {k: console.mode_output(cons[k], mode, *dirs[k], u, clamp=False) for k in ("tool", "exported")}
        errs = {k: row_errors(p, tau, mask) for k, p in pred.items()}
        score = lambda k: round(float(100 * np.mean(np.asarray(rrmse(jnp.asarray(pred[k]), s.tau, s.mask)))), 3)  # noqa: E731
        out[mode] = {"exported_json": score("exported"), "dvrk_tool_json": score("tool"),
                     "selected_model": score("model"),
                     "exported - tool": bootstrap_difference(errs["exported"], errs["tool"], draws, seed=3),
                     "selected - tool": bootstrap_difference(errs["model"], errs["tool"], draws, seed=3),
                     "selected_model_tool_limits": score("model_tool_limits"),
                     "selected (tool limits) - tool": bootstrap_difference(errs["model_tool_limits"], errs["tool"], draws,
                                                                           seed=3),
                     "clamped_fraction": {"exported_json": _per_joint_fraction(console.clamped(exported, raw["exported"]), mask),
                                          "dvrk_tool_json": _per_joint_fraction(console.clamped(tool, raw["tool"]), mask)}}
    out["measured_outside_limits"] = {"exported_json": _per_joint_fraction(console.clamped(exported, tau), mask),
                                      "dvrk_tool_json": _per_joint_fraction(console.clamped(tool, tau), mask)}
    return out


def export_dvrk(st: RealStudy, model_path: Path, n_poses: int = 20000, draws: int | None = None) -> dict:
    """The selected model as the dVRK console's gc json, chosen for what the console applies
    (:func:`pkd_jax.deploy.export_choice.choose_export` with the tool json's
    :class:`~pkd_jax.deploy.console.Console`): fits towards the tool's parameters in the per-joint
    weights of avg RRMSE, to the model's eq. 20 torques or to the console's two parts of the model
    (its mean at rest, its blend at the saturation velocity), on ``n_poses`` poses inside the
    limits, mixed with the measured training rows; chosen on the selection rows by the console's
    ``eq20``, ``rest`` and ``moving`` scores, none worse than the tool's json, "the tool's json
    unchanged" among the candidates (fewer than 40 selection rows: the tool's json). Safe torque
    limits by the tool's rule over the training rows (:func:`pkd_jax.deploy.export_choice.safe_limits`;
    the tool's own where its json unchanged is chosen, as it was scored);
    a joint departing from the tool's json by more than half the safe band on the console's
    travel outside the recorded box (:func:`console_limits`, :func:`outside_box`) falls back to
    the tool's polynomials. Written (float64) into a copy of the arm's own json
    (``<export>/gc-<ARM>-<SN>.json``), read back with the project's reader, and scored on every
    test split beside the model and the tool's json: eq. 20 as before (``test_avg_rrmse``,
    ``intervals``) and in the console's terms (``console.<mode>.<split>``, :func:`console_scores`);
    also on the test rows outside the collection box, and the largest difference to the tool's
    json over the console's travel."""
    if st.arm.gc_json is None:
        raise ValueError(f"{st.arm.name}: --export-dvrk-json needs the arm's gc-*.json as the template (none found)")
    m = load_model(model_path)
    both = lambda q: tuple(np.stack(x) for x in zip(*(m.predict_both(qi) for qi in np.asarray(q, np.float64))))  # noqa: E731
    degrees = template_degrees(st.arm.gc_json)
    tool_doc = read_json(st.arm.gc_json, "the arm's gc json")
    v = json_vector(tool_doc)   # the json's own float64 numbers: "unchanged" writes them back as they were
    p = (v.size - N_GRAVITY) // 2
    theta_tool = type(st.theta)(v[:N_GRAVITY], v[N_GRAVITY:N_GRAVITY + p].reshape(6, -1),
                                v[N_GRAVITY + p:].reshape(6, -1))
    tool = console.make_console(theta_tool, tool_doc, str(st.arm.gc_json))
    limits = safe_limits(st.train, tool.lower, tool.upper)
    theta, choice = choose_export(theta_tool, both, st.train, st.select, st.arm.limits, template_degrees=degrees,
                                  n_poses=n_poses, seed=0, console=tool, export_limits=limits)
    if "note" in choice:
        progress(f"{st.arm.name}: exported json: {choice['note']}")
    if choice["chosen"]["index"] == 0:   # the tool's json unchanged, as it was scored: its own limits
        limits = (tool.lower.copy(), tool.upper.copy())
    travel = console_limits(st.arm)
    q_travel = np.asarray(sample_q(jax.random.PRNGKey(3), CONSOLE_TRAVEL_POSES, travel), np.float64)
    q_out = q_travel[outside_box(st.arm.limits, q_travel)]
    theta, off_travel = fall_back_outside(theta, theta_tool, q_out, tool.upper - tool.lower)
    fit = fit_error(theta, both, st.arm.limits)
    diff = max_difference(theta, theta_tool, travel)
    diff["fraction_of_band"] = [round(float(d / b), 6) if b > 0 else None
                                for d, b in zip(diff["max_abs_Nm"], tool.upper - tool.lower)]
    path = Path(st.rc.export) / dvrk_json_name(st.arm.name)
    chosen = {k: choice[k] for k in ("chosen", "fallback_joints", "tool", "final", "rms_Nm", "n_poses", "seed",
                                     "n_select_rows", "rule", "note") if k in choice}
    safe = {"lower": [float(v) for v in limits[0]], "upper": [float(v) for v in limits[1]],
            "rule": ("per joint min / max of the measured training torques, never narrower than the tool json's"
                     if choice["chosen"]["index"] != 0 else "the tool json's (its json unchanged was chosen)")}
    write_dvrk_json(theta, st.arm.gc_json, path, {"model": Path(model_path).name, "row": m.meta.get("row"),
                                                   "rule": "choose_export on the selection rows", "choice": chosen,
                                                   "safe_limits": safe, "outside_box_fallback": off_travel,
                                                   "fit_rrmse_vs_model": fit}, limits=limits)
    back = from_dvrk_json(path)
    exported = console.make_console(back, read_json(path, "the exported gc json"), str(path))
    scores, intervals, outside, on_console = {}, {}, {}, {mode: {} for mode in console.MODES}
    draws = st.rc.draws if draws is None else draws
    for k, s in st.tests.items():
        if float(np.asarray(s.mask).sum()) < 1:
            continue
        q, u, tau = (np.asarray(x, np.float64) for x in (s.q, s.u, s.tau))
        mb = both(q)
        pm = np.where(u > 0.5, *mb)
        pj, pt = np.asarray(ptm_predict(back, s.q, s.u)), np.asarray(ptm_predict(st.theta, s.q, s.u))
        row = lambda pred: round(float(100 * np.mean(np.asarray(rrmse(pred, s.tau, s.mask)))), 3)  # noqa: E731
        scores[k] = {"exported_json": row(jnp.asarray(pj)), "dvrk_tool_json": row(jnp.asarray(pt)),
                     "selected_model": row(jnp.asarray(pm, jnp.float32))}
        ej, et = row_errors(pj, tau, np.asarray(s.mask)), row_errors(pt, tau, np.asarray(s.mask))
        intervals[k] = {"exported_json": bootstrap_row(ej, draws), "dvrk_tool_json": bootstrap_row(et, draws),
                        "exported - tool": bootstrap_difference(ej, et, draws)}
        cs = console_scores(s, tool, exported, mb, draws)
        for mode in console.MODES:
            on_console[mode][k] = cs[mode]
        on_console.setdefault("measured_outside_limits", {})[k] = cs["measured_outside_limits"]
        off = outside_box(st.arm.limits, q) & (row_mask(np.asarray(s.mask), 2) > 0)
        if off.any():
            avg = lambda p: round(float(100 * np.mean(np.sqrt(((p - tau)[off] ** 2).sum(0) / (tau[off] ** 2).sum(0)))), 3)  # noqa: E731
            outside[k] = {"rows": int(off.sum()), "exported_json": avg(pj), "dvrk_tool_json": avg(pt)}
    progress(f"exported the selected model as {path} (choice on the selection rows: {choice['chosen']}, "
             f"fallback joints {choice['fallback_joints']}, outside the box {off_travel['fallback_joints']}; "
             f"selection {choice['final']['select_avg_rrmse'] * 100:.1f} % "
             f"vs the tool's {choice['tool']['select_avg_rrmse'] * 100:.1f} %): " + "; ".join(
                 f"{k} exported json {v['exported_json']:.1f} %, dVRK json {v['dvrk_tool_json']:.1f} %, "
                 f"model {v['selected_model']:.1f} %" for k, v in scores.items()))
    for k in scores:
        progress(f"  {k} on the console: " + "; ".join(
            f"{mode} exported {on_console[mode][k]['exported_json']:.1f} % / tool {on_console[mode][k]['dvrk_tool_json']:.1f} %"
            f" / model {on_console[mode][k]['selected_model']:.1f} %" for mode in console.MODES))
    return {"path": str(path), "fit_rrmse_vs_model": fit, "test_avg_rrmse": scores, "intervals": intervals,
            "console": on_console, "safe_limits": safe,
            "choice": {**chosen, "candidates": choice["candidates"]}, "outside_collection_box": outside,
            "console_travel_deg": {"lower": np.degrees(travel.lower).round(2).tolist(),
                                   "upper": np.degrees(travel.upper).round(2).tolist(),
                                   "coupling_q2_plus_q3": [round(float(np.degrees(travel.coupling_lower)), 2),
                                                           round(float(np.degrees(travel.coupling_upper)), 2)]},
            "outside_box_departure": off_travel,
            "max_difference_to_tool_over_console_travel": diff}
