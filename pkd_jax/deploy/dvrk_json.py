"""A learned model as a dVRK console gravity-compensation json (``gc-<ARM>-<SN>.json``).

The dVRK console's MTM gravity compensation runs only the MLSE4POL teacher (eq. 20),

    tau(q, u) = g dpsi/dq(q) theta_g + u P(q; theta_pos) + (1 - u) P(q; theta_neg),

with its parameters read from ``GC_controller.gc_dynamic_params_pos`` / ``_neg`` (40 numbers
each: theta_g (10), then 6 joints x 5 polynomial coefficients, joint-major, constant term
first; see ``docs/interchange.md``). A learned model therefore reaches an unmodified console
only as its best MLSE4POL approximation: :func:`fit_mlse4pol` samples dense poses inside the
joint limits, evaluates the model's holding torques after positive and negative motion, and
fits both directions with the teacher's own least squares
(:func:`pkd_jax.teacher.mlse4pol.identify`). :func:`write_dvrk_json` puts the fitted numbers
into a copy of the arm's own json, every other byte of the template unchanged, and marks the
file's origin in a top-level ``"pkd_jax"`` field that the console ignores.

The approximation is only as good as eq. 20 can follow the model (per-joint polynomials cannot
represent cross-joint disturbances): :func:`fit_error` measures what is lost, and belongs in
the origin record.

The choice of the exported parameters (fits in the metric's weights, penalised towards the
tool's json, chosen on a selection split by what the console applies) is
:mod:`pkd_jax.deploy.export_choice`; the byte-preserving text edit is :mod:`pkd_jax.deploy.json_text`.
"""
from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.sampling import sample_q
from pkd_jax.core.types import JointLimits
from pkd_jax.deploy.console import LIMIT_FIELDS
from pkd_jax.deploy.json_text import list_text, load_text, members, origin_layout, origin_value, span
from pkd_jax.experiment.store import atomic_write_text
from pkd_jax.teacher.mlse4pol import DEGREE, PTMParams, identify, ptm_both
from pkd_jax.teacher.mtm_basis import N_GRAVITY

DOF = 6
N_PARAMS = N_GRAVITY + DOF * (DEGREE + 1)   # 40 numbers per direction
PARAM_FIELDS = ("gc_dynamic_params_pos", "gc_dynamic_params_neg")
ORIGIN_FIELD = "pkd_jax"
"""Top-level field of the written json that records where its parameters came from."""

PredictBoth = Callable[[jnp.ndarray], tuple]


def dvrk_json_name(arm_name: str) -> str:
    """The file name the dVRK console reads for an arm: ``"MTML_34863"`` -> ``"gc-MTML-34863.json"``."""
    arm, sep, sn = str(arm_name).rpartition("_")
    if not (sep and arm and sn):
        raise ValueError(f"dvrk_json_name: arm name {arm_name!r} is not '<ARM>_<SN>' (e.g. 'MTML_34863')")
    return f"gc-{arm}-{sn}.json"


def predict_host(predict_both: PredictBoth, q: jnp.ndarray, who: str) -> tuple[np.ndarray, np.ndarray]:
    out = predict_both(q)
    if not (isinstance(out, (tuple, list)) and len(out) == 2):
        raise ValueError(f"{who}: predict_both(q) must return (tau_pos, tau_neg), got {type(out).__name__}")
    tp, tn = (np.asarray(t, np.float64) for t in out)
    for name, t in (("tau_pos", tp), ("tau_neg", tn)):
        if t.shape != q.shape:
            raise ValueError(f"{who}: predict_both returned {name} of shape {t.shape} for q of shape {q.shape}")
        bad = ~np.all(np.isfinite(t), axis=1)
        if bad.any():
            raise ValueError(f"{who}: predict_both returned NaN or inf in {name} at {int(bad.sum())} of "
                             f"{len(t)} poses (first: q = {np.asarray(q)[int(np.argmax(bad))].tolist()} rad)")
    return tp, tn


def check_limits(limits: JointLimits, who: str) -> None:
    if np.size(limits.lower) != DOF:
        raise ValueError(f"{who}: the dVRK MLSE4POL model has {DOF} joints, the limits have {np.size(limits.lower)}")


def fit_mlse4pol(predict_both: PredictBoth, limits: JointLimits, *, n_poses: int = 20000, seed: int = 0,
                 degrees: Sequence[int] | None = None, ridge: float = 1e-9) -> PTMParams:
    """The MLSE4POL parameters (eq. 20) closest in least squares to a model's holding torques.

    ``n_poses`` configurations q are drawn uniformly inside ``limits`` (box and coupling limit,
    :func:`pkd_jax.core.sampling.sample_q` with key ``seed``); ``predict_both(q)`` gives the
    model's (tau_pos, tau_neg), each (N, 6) N*m, after positive / negative motion of every
    joint. The positive rows (u = 1) and the negative rows (u = 0) are stacked and fitted by
    :func:`pkd_jax.teacher.mlse4pol.identify` with ``degrees`` (per joint polynomial order,
    <= 4; None: 4 everywhere; :func:`template_degrees` reads an arm json's) and ``ridge``.

    For a trained net ``predict_both = lambda q: pkd_jax.core.model.predict_both(params, stats,
    q, revolute)``; for an ensemble the mean over members of the same.
    Raises ValueError for limits of another arm, a model output of the wrong shape or with
    NaN / inf, and a fit that is not finite.
    """
    who = "fit_mlse4pol"
    check_limits(limits, who)
    if n_poses < 1:
        raise ValueError(f"{who}: n_poses must be >= 1, got {n_poses}")
    if degrees is not None:
        deg = np.asarray(degrees).reshape(-1)
        if deg.size != DOF or np.any(deg < 0) or np.any(deg > DEGREE) or np.any(deg != np.round(deg)):
            raise ValueError(f"{who}: degrees must be {DOF} integers in 0..{DEGREE}, got {list(degrees)}")
    q = sample_q(jax.random.PRNGKey(seed), int(n_poses), limits)
    tp, tn = predict_host(predict_both, q, who)
    q2 = np.concatenate([np.asarray(q, np.float64)] * 2)
    u2 = np.concatenate([np.ones(tp.shape), np.zeros(tn.shape)])
    theta = identify(q2, u2, np.concatenate([tp, tn]), None, degrees, ridge)
    if not all(np.all(np.isfinite(np.asarray(t))) for t in theta):
        raise ValueError(f"{who}: the least-squares fit gave NaN or inf (n_poses={n_poses}, ridge={ridge}, "
                         f"degrees={degrees})")
    return theta


def fit_error(theta: PTMParams, predict_both: PredictBoth, limits: JointLimits, *, n_poses: int = 4000,
              seed: int = 1) -> dict:
    """How well ``theta`` follows the model, on fresh poses (key ``seed``, not the fit's):
    per-joint RRMSE in % of the model's torques, after positive and negative motion, and
    their average, per-joint sqrt(mean(err^2) / mean(tau^2)) as
    :func:`pkd_jax.core.metrics.rrmse` (for the origin record of :func:`write_dvrk_json`)."""
    who = "fit_error"
    check_limits(limits, who)
    q = sample_q(jax.random.PRNGKey(seed), int(n_poses), limits)
    tp, tn = predict_host(predict_both, q, who)
    pp, pn = (np.asarray(t, np.float64) for t in ptm_both(theta, q))
    ep, en = (100 * np.sqrt(((p - t) ** 2).mean(0) / (t ** 2).mean(0)) for p, t in ((pp, tp), (pn, tn)))
    return {"rrmse_pos_percent": [round(float(x), 4) for x in ep],
            "rrmse_neg_percent": [round(float(x), 4) for x in en],
            "avg_rrmse_percent": round(float((ep.mean() + en.mean()) / 2), 4),
            "n_poses": int(n_poses), "seed": int(seed)}


def _fit_method(tp: np.ndarray, tn: np.ndarray) -> str:
    """"1POL" where a joint's coefficients above the linear term are all zero, else "4POL"."""
    return "1POL" if not (np.any(tp[2:]) or np.any(tn[2:])) else "4POL"


def template_degrees(template: str | Path) -> tuple[int, ...] | None:
    """Per-joint polynomial orders of an arm json's ``lse.jointN.fit_method`` (``"1POL"`` -> 1,
    ``"4POL"`` -> 4, a missing joint 4), for :func:`fit_mlse4pol`'s ``degrees``; None if the
    json has no ``lse`` section."""
    path = Path(template)
    _, d = load_text(path)
    lse = d.get("lse")
    if not isinstance(lse, dict):
        return None
    out = []
    for j in range(1, DOF + 1):
        jd = lse.get(f"joint{j}")
        m = jd.get("fit_method", f"{DEGREE}POL") if isinstance(jd, dict) else f"{DEGREE}POL"
        if not (isinstance(m, str) and m.endswith("POL") and m[:-3].isdigit() and 0 <= int(m[:-3]) <= DEGREE):
            raise ValueError(f"{path}: 'lse.joint{j}.fit_method' is {m!r}, not '<k>POL' with k <= {DEGREE}")
        out.append(int(m[:-3]))
    return tuple(out)




def _theta_vectors(theta: PTMParams) -> tuple[np.ndarray, np.ndarray]:
    g, tp, tn = (np.asarray(t, np.float64) for t in theta)
    want = ((N_GRAVITY,), (DOF, DEGREE + 1), (DOF, DEGREE + 1))
    for name, a, s in zip(PTMParams._fields, (g, tp, tn), want):
        if a.shape != s:
            raise ValueError(f"write_dvrk_json: {name} has shape {a.shape}; the dVRK json holds {s} "
                             f"({N_GRAVITY} gravity parameters + {DOF} x {DEGREE + 1} coefficients per direction)")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"write_dvrk_json: {name} contains NaN or inf")
    return np.concatenate([g, tp.reshape(-1)]), np.concatenate([g, tn.reshape(-1)])


def write_dvrk_json(theta: PTMParams, template: str | Path, out_path: str | Path, origin: dict,
                    limits: tuple | None = None) -> Path:
    """Write ``theta`` into a copy of the arm's dVRK json ``template`` at ``out_path`` (atomic).

    Only ``GC_controller.gc_dynamic_params_pos`` / ``_neg`` get new numbers (theta_g then
    theta_pos / theta_neg joint-major, floats at full precision), in the layout of the
    template's lists. Where the template has ``lse.jointN.fit_method``, it is kept consistent
    with theta: ``"1POL"`` for a joint whose coefficients above the linear term are all zero,
    else ``"4POL"`` (unchanged when theta has the template's orders, see
    :func:`template_degrees`). A top-level ``"pkd_jax"`` field (replaced if the template has
    one, else appended last) records ``origin`` (e.g. model, commit, poses fitted on,
    :func:`fit_error`) and the template's file name. Every other byte of the template is
    kept: fields, key order, ``version``, number spellings, indentation, line endings. The
    file name the console reads is :func:`dvrk_json_name`; ``out_path`` is the caller's.

    Raises ValueError for a template that is not a JSON object, lacks ``GC_controller`` or its
    two lists, or whose lists do not hold 40 numbers; for theta of the wrong shape or with NaN /
    inf; and for an origin that is not a JSON-serialisable dict.

    ``limits``: (lower, upper), 6 numbers each (N*m), written over the first 6 entries of
    ``GC_controller.safe_lower_torque_limit`` / ``safe_upper_torque_limit`` (the 7th, the
    gripper's, kept), e.g. :func:`safe_limits`; ValueError where the template lacks those lists or
    lower > upper.
    """
    template, out_path = Path(template), Path(out_path)
    pos, neg = _theta_vectors(theta)
    if not isinstance(origin, dict):
        raise ValueError(f"write_dvrk_json: origin must be a dict, got {type(origin).__name__}")
    record = {"template": template.name, **origin}
    try:
        json.dumps(record, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"write_dvrk_json: origin is not JSON-serialisable without NaN ({e})") from None

    text, d = load_text(template)
    gc = d.get("GC_controller")
    if not isinstance(gc, dict):
        raise ValueError(f"{template}: missing field 'GC_controller' (is this a dVRK gc-<ARM>-<SN>.json?)")
    for f in PARAM_FIELDS:
        if f not in gc:
            raise ValueError(f"{template}: missing field 'GC_controller.{f}'")
        if not (isinstance(gc[f], list) and len(gc[f]) == N_PARAMS
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in gc[f])):
            n = len(gc[f]) if isinstance(gc[f], list) else "not a list"
            raise ValueError(f"{template}: 'GC_controller.{f}' must hold {N_PARAMS} numbers, has {n}")

    top, _ = members(text, 0, str(template))
    edits = []                                            # (start, end, new text)
    gc_members, _ = members(text, span(top, "GC_controller")[0], f"{template}: GC_controller")
    for f, vec in zip(PARAM_FIELDS, (pos, neg)):
        a, b = span(gc_members, f)
        edits.append((a, b, list_text(text[a:b], vec)))
    expected = json.loads(text)
    expected["GC_controller"]["gc_dynamic_params_pos"] = [float(x) for x in pos]
    expected["GC_controller"]["gc_dynamic_params_neg"] = [float(x) for x in neg]
    if limits is not None:
        lo, hi = (np.asarray(x, np.float64).reshape(-1) for x in limits)
        if lo.shape != (DOF,) or hi.shape != (DOF,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"write_dvrk_json: limits must be two lists of {DOF} finite numbers (N m)")
        if np.any(lo > hi):
            raise ValueError(f"write_dvrk_json: safe lower limits above the upper: {lo.tolist()} vs {hi.tolist()}")
        for f, vec in zip(LIMIT_FIELDS, (lo, hi)):
            old_list = gc.get(f)
            if not (isinstance(old_list, list) and len(old_list) >= DOF
                    and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in old_list)):
                raise ValueError(f"{template}: 'GC_controller.{f}' must be a list of at least {DOF} numbers")
            full = np.concatenate([vec, np.asarray(old_list[DOF:], np.float64)])
            a, b = span(gc_members, f)
            edits.append((a, b, list_text(text[a:b], full)))
            expected["GC_controller"][f] = [float(x) for x in full]
    lse = d.get("lse")
    if isinstance(lse, dict) and span(top, "lse") is not None:
        lse_members, _ = members(text, span(top, "lse")[0], f"{template}: lse")
        tp, tn = np.asarray(theta.theta_pos), np.asarray(theta.theta_neg)
        for j in range(DOF):
            jd = lse.get(f"joint{j + 1}")
            if not (isinstance(jd, dict) and isinstance(jd.get("fit_method"), str)):
                continue
            method = _fit_method(tp[j], tn[j])
            if jd["fit_method"] != method:
                jm, _ = members(text, span(lse_members, f"joint{j + 1}")[0], f"{template}: lse.joint{j + 1}")
                a, b = span(jm, "fit_method")
                edits.append((a, b, json.dumps(method)))
                expected["lse"][f"joint{j + 1}"]["fit_method"] = method
    between, colon, indent = origin_layout(text, top)
    value = origin_value(record, between, colon, indent)
    old = span(top, ORIGIN_FIELD)
    if old is not None:
        edits.append((old[0], old[1], value))
    else:                                                 # appended as the last member
        last = top[-1][3]
        edits.append((last, last, between + json.dumps(ORIGIN_FIELD) + colon + value))
    expected[ORIGIN_FIELD] = json.loads(json.dumps(record))

    out = text
    for a, b, new in sorted(edits, reverse=True):
        out = out[:a] + new + out[b:]
    if json.loads(out) != expected:   # the splice is exact or nothing is written
        raise RuntimeError(f"write_dvrk_json: the edited text of {template} does not parse to the intended json")
    return atomic_write_text(out_path, out)


__all__ = ["DOF", "N_PARAMS", "ORIGIN_FIELD", "PARAM_FIELDS", "check_limits", "dvrk_json_name", "fit_error",
           "fit_mlse4pol", "predict_host", "template_degrees", "write_dvrk_json"]
