"""The dVRK gravity-compensation tool's own identification, replayed on its recordings.

The tool (jhu-dvrk/dvrk-gravity-compensation: MATLAB ``mlse.m`` with ``lse.m``,
``config_lse.m``, ``analytical_regressor_mat_dual_dir.m``; its Python / ROS 2 port
``scripts/identify_params.py``) identifies the MLSE4POL parameters of eq. 20 (the model of
:mod:`pkd_jax.teacher.mlse4pol`) from its joint sweeps in six least-squares steps:

1. **Readings.** Per pose and joint, the readings of torque within ``std_filter`` standard
   deviations of their mean are kept (the deviation floored at 1e-4 N m; all readings where none
   is left); the pose's torque *and angle* of that joint are the means over the kept readings.
2. **Poses.** Of every sweep, poses 1, 2 and the last are dropped (``Torques_data(:,:,3:end-1)``:
   the sweep's first poses are reached from the far end of the previous sweep, the last one sits
   at a limit).
3. **Steps, joint 6 down to joint 1.** Step k fits only joint k's torque, on the rows of joint
   k's sweeps (pos sweeps with the pos polynomial, neg sweeps with the neg one), regressor at the
   filtered angles. Its unknowns are the parameters that enter joint k's torque (the gravity
   parameters whose potential terms depend on q_k and joint k's two polynomials) less those known:
   the parameters of the steps before (joints > k) and the coefficients that joint k's
   ``fit_method`` fixes to 0 (``kPOL``: the coefficients above order k; ``drift``: all but the
   constant; ``origin``: all). The known part is subtracted from the torque and the rest solved by
   the pseudo-inverse (singular values below max(m, n) * eps * s_max dropped, as MATLAB's
   ``pinv``).
4. **The json.** ``gc_dynamic_params_pos`` = (theta_g, theta_pos), ``_neg`` = (theta_g,
   theta_neg); the safe torque limits from the torques of the rows of every step: MATLAB
   their minimum / maximum, the port the 5 % / 95 % quantiles, rounded to 5 decimals.

With the gravity parameters of joint k's steps known, each step fits 2 of them (joints 6..2:
theta_g[8:10], [6:8], [4:6], [2:4], [0:2]; joint 1's torque has no gravity term).

The port differs from ``mlse.m`` in three places, each a :class:`ToolFitSettings` field: the
readings' standard deviation (MATLAB's ``std``: n - 1; numpy's ``np.std``: n), the dropped poses
(the port keeps all) and the safe limits. ``variant="matlab"`` (default) or ``"python"``.
"""
from __future__ import annotations

from typing import Any, Iterable, NamedTuple

import jax.numpy as jnp
import numpy as np

from pkd_jax.core.constants import GRAVITY
from pkd_jax.core.metrics import rrmse
from pkd_jax.teacher import mlse4pol
from pkd_jax.teacher.mlse4pol import DEGREE, PTMParams
from pkd_jax.teacher.mtm_basis import N_GRAVITY

N_JOINTS = 6
"""Joints of the model (joint 7's torque is recorded, enters the safe limits, and is not fitted)."""
N_RECORDED = 7
"""Joints of a recorded pose."""
N_PARAMS = N_GRAVITY + 2 * N_JOINTS * (DEGREE + 1)
"""70: theta_g, then theta_pos and theta_neg joint-major (constant first), the tool's order."""

FIT_METHODS = {"4POL": 4, "3POL": 3, "2POL": 2, "1POL": 1, "drift": 0, "origin": -1}
"""``fit_method`` of ``config_lse.m`` -> the highest polynomial order it fits (-1: none)."""

VARIANTS = ("matlab", "python")


class ToolFitSettings(NamedTuple):
    fit_method: tuple[str, ...]   # per joint 1..6 (index 0 = joint 1)
    joints: tuple[int, ...]       # the steps' swept joints, 1-based, in the tool's order 6..1
    std_filter: float = 0.3       # readings kept within std_filter standard deviations of their mean
    g_constant: float = 9.81      # the tool's g (the regressor scales with it)
    std_ddof: int = 1             # MATLAB std: 1; numpy np.std: 0
    drop_first: int = 2           # poses dropped at a sweep's start
    drop_last: int = 1            # and at its end
    limits: str = "minmax"        # safe torque limits: "minmax" (mlse.m) or "quantile" (5 / 95 %)


class ToolFitReport(NamedTuple):
    params: np.ndarray            # (70,) float64 in the tool's order (theta_g, pos, neg)
    rows: dict                    # joint (1-based) -> (pos rows, neg rows) of its step
    readings: dict                # joint -> (kept, total) readings of the swept joint's torque in those rows
    poses_dropped: int            # poses left out by drop_first / drop_last over all sweeps used
    safe_upper: np.ndarray        # (7,) N m (one per recorded joint), rounded to 5 decimals
    safe_lower: np.ndarray        # (7,)
    settings: ToolFitSettings


def settings_from_config(config: dict, variant: str = "matlab") -> ToolFitSettings:
    """The tool's fit settings from a recording's config: the ``lse`` section of its
    ``gc-<ARM>-<SN>.json`` (or of ``mlse_config.json``), given as the whole dict or the section.

    ``lse.joint<k>.fit_method`` for every joint present (those are the joints identified, in the
    order 6..1), ``lse.std_filter``, ``lse.g_constant`` (default 9.81). ``variant``: "matlab"
    (``mlse.m``) or "python" (``identify_params.py``)."""
    if variant not in VARIANTS:
        raise ValueError(f"dvrk tool fit: variant must be one of {VARIANTS}, got {variant!r}")
    if not isinstance(config, dict):
        raise ValueError(f"dvrk tool fit: config must be a dict, got {type(config).__name__}")
    lse = config.get("lse", config)
    if not isinstance(lse, dict):
        raise ValueError("dvrk tool fit: config field 'lse' must be an object")
    methods, joints = [], []
    for k in range(1, N_JOINTS + 1):
        entry = lse.get(f"joint{k}")
        if entry is None:
            methods.append("4POL")
            continue
        m = entry.get("fit_method") if isinstance(entry, dict) else None
        if m not in FIT_METHODS:
            raise ValueError(f"dvrk tool fit: lse.joint{k}.fit_method must be one of {list(FIT_METHODS)}, got {m!r}")
        methods.append(m)
        joints.append(k)
    if not joints:
        raise ValueError("dvrk tool fit: config has no lse.joint<k> entry (no joint to identify)")
    for key in ("std_filter",):
        if key not in lse:
            raise ValueError(f"dvrk tool fit: config misses 'lse.{key}'")
    std_filter = float(lse["std_filter"])
    g = float(lse.get("g_constant", 9.81))
    if not (np.isfinite(std_filter) and std_filter > 0):
        raise ValueError(f"dvrk tool fit: lse.std_filter must be > 0, got {lse['std_filter']!r}")
    if not (np.isfinite(g) and g > 0):
        raise ValueError(f"dvrk tool fit: lse.g_constant must be > 0, got {lse.get('g_constant')!r}")
    base = ToolFitSettings(tuple(methods), tuple(sorted(joints, reverse=True)), std_filter, g)
    if variant == "python":
        return base._replace(std_ddof=0, drop_first=0, drop_last=0, limits="quantile")
    return base


def filtered_pose(position: np.ndarray, effort: np.ndarray, std_filter: float, ddof: int = 1):
    """The tool's readings filter for a set of poses (``torques_data_process``).

    ``position``, ``effort``: (n, J, R) readings. Per pose and joint, readings with
    |effort - mean| <= max(std, 1e-4) * std_filter are kept (all where none is); returns the
    means of the kept readings' angle and torque, each (n, J), and the kept count (n, J)."""
    position = np.asarray(position, np.float64)
    effort = np.asarray(effort, np.float64)
    mean = effort.mean(-1, keepdims=True)
    std = np.maximum(effort.std(-1, ddof=ddof, keepdims=True), 1e-4) if effort.shape[-1] > ddof else \
        np.full(mean.shape, 1e-4)
    keep = (effort <= mean + std * std_filter) & (effort >= mean - std * std_filter)
    keep = np.where(keep.any(-1, keepdims=True), keep, True)
    n = keep.sum(-1)
    return (np.where(keep, position, 0.0).sum(-1) / n, np.where(keep, effort, 0.0).sum(-1) / n, n)


def _check_sweep(i: int, s: Any) -> tuple[int, int, np.ndarray, np.ndarray]:
    try:
        joint, direction = int(s.joint), int(s.direction)
        pos, eff = np.asarray(s.position, np.float64), np.asarray(s.effort, np.float64)
    except AttributeError as e:
        raise ValueError(f"dvrk tool fit: sweep {i} lacks a field ({e})") from None
    if not 0 <= joint < N_JOINTS:
        raise ValueError(f"dvrk tool fit: sweep {i}: joint must be 0..5 (0-based), got {joint}")
    if direction not in (0, 1):
        raise ValueError(f"dvrk tool fit: sweep {i}: direction must be 1 (pos) or 0 (neg), got {direction}")
    if pos.ndim != 3 or pos.shape[1] not in (N_JOINTS, N_RECORDED) or eff.shape != pos.shape or pos.shape[-1] < 1:
        raise ValueError(f"dvrk tool fit: sweep {i}: position and effort must share a shape (n, 7, R) or (n, 6, R); "
                         f"got {pos.shape}, {eff.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(eff))):
        raise ValueError(f"dvrk tool fit: sweep {i} (joint {joint + 1}, "
                         f"{'pos' if direction else 'neg'}) holds NaN or inf readings")
    return joint, direction, pos, eff


def gravity_support(psi=mlse4pol.psi_mtm, n_probe: int = 8) -> np.ndarray:
    """(6, 10) bool: which gravity parameters enter each joint's torque (the tool's
    ``analytical_bool_regressor_mat``), read off the basis' regressor at fixed probe poses."""
    q = np.random.default_rng(0).uniform(-np.pi, np.pi, (n_probe, N_JOINTS))
    a = mlse4pol.design_matrix(q, np.ones_like(q), psi=psi).reshape(n_probe, N_JOINTS, -1)
    return np.abs(a[..., :N_GRAVITY]).max(0) > 1e-9


def _poly_cols(j: int, direction: int) -> np.ndarray:
    start = N_GRAVITY + (0 if direction else N_JOINTS) * (DEGREE + 1) + j * (DEGREE + 1)
    return np.arange(start, start + DEGREE + 1)


def fit(sweeps: Iterable[Any], config: dict, variant: str = "matlab",
        settings: ToolFitSettings | None = None) -> tuple[PTMParams, ToolFitReport]:
    """The PTMParams the dVRK tool writes from its sweeps, and a report (module docstring).

    ``sweeps``: records with ``joint`` (0-based swept joint), ``direction`` (1 pos, 0 neg),
    ``position`` and ``effort`` (n, 7, R) readings (rad, N m; (n, 6, R) without joint 7, whose
    torque then has no safe limit), in any order (``commanded`` is not used: the tool regresses on
    the measured angles). ``config``: the recording's config with the
    tool's ``lse`` section (:func:`settings_from_config`); ``settings`` overrides it."""
    st = settings if settings is not None else settings_from_config(config, variant)
    if st.limits not in ("minmax", "quantile"):
        raise ValueError(f"dvrk tool fit: limits must be 'minmax' or 'quantile', got {st.limits!r}")
    per_joint: dict[int, list] = {k: [] for k in range(N_JOINTS)}
    dropped, width = 0, None
    for i, s in enumerate(sweeps):
        joint, direction, pos, eff = _check_sweep(i, s)
        if width is None:
            width = pos.shape[1]
        elif pos.shape[1] != width:
            raise ValueError(f"dvrk tool fit: the sweeps mix 6 and 7 recorded joints (sweep {i}: {pos.shape[1]})")
        if joint + 1 not in st.joints:
            continue
        q, tau, kept = filtered_pose(pos, eff, st.std_filter, st.std_ddof)
        n = q.shape[0]
        sl = slice(st.drop_first, n - st.drop_last)
        dropped += n - len(range(n)[sl])
        per_joint[joint].append((direction, q[sl], tau[sl], kept[sl, joint], eff.shape[-1]))
    support = gravity_support()
    g_scale = st.g_constant / GRAVITY
    known: dict[int, float] = {}
    x = np.zeros(N_PARAMS)
    rows, readings, taus = {}, {}, []
    for k in st.joints:
        j = k - 1
        blocks = per_joint[j]
        if not any(len(b[1]) for b in blocks):
            raise ValueError(f"dvrk tool fit: no rows of joint {k}'s sweeps to identify it "
                             f"(after dropping {st.drop_first} + {st.drop_last} poses a sweep)")
        q = np.concatenate([b[1] for b in blocks])
        u = np.concatenate([np.full(len(b[1]), float(b[0])) for b in blocks])
        tau = np.concatenate([b[2][:, j] for b in blocks])
        taus.extend(b[2] for b in blocks)
        a = mlse4pol.design_matrix(q[:, :N_JOINTS], np.repeat(u[:, None], N_JOINTS, 1))
        a = a.reshape(len(q), N_JOINTS, -1)[:, j]
        a[:, :N_GRAVITY] *= g_scale
        order = FIT_METHODS[st.fit_method[j]]
        for d in (1, 0):
            for c in _poly_cols(j, d)[order + 1:]:
                known.setdefault(int(c), 0.0)          # the fit_method's prior; earlier steps win
        cand = [c for c in range(N_GRAVITY) if support[j, c]] + \
            [int(c) for d in (1, 0) for c in _poly_cols(j, d)]
        unknown = [c for c in cand if c not in known]
        kn = np.array(sorted(known))
        b = tau - (a[:, kn] @ np.array([known[c] for c in kn]) if len(kn) else 0.0)
        sol = _pinv_solve(a[:, unknown], b)
        for c, v in zip(unknown, sol):
            known[c] = float(v)
        rows[k] = (int((u == 1).sum()), int((u == 0).sum()))
        readings[k] = (int(sum(b_[3].sum() for b_ in blocks)), int(sum(len(b_[1]) * b_[4] for b_ in blocks)))
    for c, v in known.items():
        x[c] = v
    all_tau = np.concatenate(taus)                                        # (rows, recorded joints)
    if st.limits == "minmax":
        upper, lower = all_tau.max(0), all_tau.min(0)
    else:
        upper, lower = np.quantile(all_tau, 0.95, axis=0), np.quantile(all_tau, 0.05, axis=0)
    report = ToolFitReport(x, rows, readings, dropped, np.round(upper, 5), np.round(lower, 5), st)
    return params_from_vector(x), report


def _pinv_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimum-norm least squares by the SVD, singular values below max(m, n) * eps * s_max
    dropped (MATLAB ``pinv``'s default tolerance)."""
    if a.shape[1] == 0:
        return np.zeros(0)
    uu, s, vt = np.linalg.svd(a, full_matrices=False)
    ok = s > max(a.shape) * np.finfo(np.float64).eps * s[0]
    return vt[ok].T @ ((uu[:, ok].T @ b) / s[ok])


def params_from_vector(x: np.ndarray) -> PTMParams:
    """The tool's 70-vector (theta_g, pos, neg) as PTMParams (float32, as the other teachers)."""
    x = np.asarray(x, np.float64)
    if x.shape != (N_PARAMS,):
        raise ValueError(f"dvrk tool fit: a parameter vector holds {N_PARAMS} numbers, got shape {x.shape}")
    p = N_JOINTS * (DEGREE + 1)
    f32 = lambda z: jnp.asarray(z, jnp.float32)
    return PTMParams(f32(x[:N_GRAVITY]), f32(x[N_GRAVITY:N_GRAVITY + p].reshape(N_JOINTS, -1)),
                     f32(x[N_GRAVITY + p:].reshape(N_JOINTS, -1)))


def vector_from_params(theta: PTMParams) -> np.ndarray:
    """(70,) float64: theta_g, theta_pos.ravel(), theta_neg.ravel() (the tool's order)."""
    return np.concatenate([np.asarray(theta.theta_g, np.float64).ravel(),
                           np.asarray(theta.theta_pos, np.float64).ravel(),
                           np.asarray(theta.theta_neg, np.float64).ravel()])


def json_vector(gc_json: dict) -> np.ndarray:
    """(70,) float64 of a tool json (the parsed ``gc-<ARM>-<SN>.json``): theta_g and theta_pos
    from ``GC_controller.gc_dynamic_params_pos``, theta_neg from ``_neg`` (the checks of
    :func:`pkd_jax.teacher.mlse4pol.from_dvrk_json`, which reads the same numbers in float32)."""
    gc = gc_json.get("GC_controller") if isinstance(gc_json, dict) else None
    if not isinstance(gc, dict):
        raise ValueError("dvrk tool fit: the tool json has no 'GC_controller' object")
    half = N_GRAVITY + N_JOINTS * (DEGREE + 1)
    vec = []
    for f in ("gc_dynamic_params_pos", "gc_dynamic_params_neg"):
        a = np.asarray(gc.get(f, []), np.float64).ravel()
        if a.shape != (half,) or not np.all(np.isfinite(a)):
            raise ValueError(f"dvrk tool fit: 'GC_controller.{f}' must hold {half} finite numbers")
        vec.append(a)
    if not np.allclose(vec[0][:N_GRAVITY], vec[1][:N_GRAVITY], rtol=1e-9, atol=1e-12):
        raise ValueError("dvrk tool fit: the gravity parameters (first 10) of gc_dynamic_params_pos and _neg differ")
    return np.concatenate([vec[0], vec[1][N_GRAVITY:]])


def parameter_names() -> list[str]:
    """Names of the 70 parameters: ``theta_g[k]`` (0-based), ``pos j<J> a<k>``, ``neg j<J> a<k>``
    (J 1-based joint, a<k> the coefficient of q^k)."""
    return ([f"theta_g[{k}]" for k in range(N_GRAVITY)]
            + [f"{d} j{j + 1} a{k}" for d in ("pos", "neg") for j in range(N_JOINTS) for k in range(DEGREE + 1)])


REL_TOL = 0.01
"""A reproduced parameter agrees with the tool's within 1 % of it ..."""
ABS_TOL = 1e-4
"""... or within 1e-4 absolute (a parameter near 0)."""


def compare_params(ours: np.ndarray, tool: np.ndarray) -> list[dict]:
    """Per parameter: name, tool's and our value, absolute and relative difference, and whether
    it agrees (|d| <= max(REL_TOL |tool|, ABS_TOL))."""
    ours, tool = np.asarray(ours, np.float64), np.asarray(tool, np.float64)
    out = []
    for name, a, b in zip(parameter_names(), ours, tool):
        d = abs(a - b)
        out.append({"name": name, "tool": float(b), "ours": float(a), "abs_diff": float(d),
                    "rel_diff": float(d / abs(b)) if b != 0 else (0.0 if d == 0 else float("inf")),
                    "agrees": bool(d <= max(REL_TOL * abs(b), ABS_TOL))})
    return out


def reproduction_report(sweeps: Iterable[Any], config: dict, tool_theta: np.ndarray | PTMParams,
                        test_sets: dict | None = None, variant: str = "matlab",
                        settings: ToolFitSettings | None = None) -> dict:
    """The tool's identification replayed on its own sweeps against the json it wrote.

    ``tool_theta``: the json's parameters, the 70-vector (:func:`json_vector`) or PTMParams (e.g.
    ``mlse4pol.from_dvrk_json``: float32, so exact to ~1e-7 relative only). ``test_sets``: split name ->
    Samples to score both on (avg RRMSE over joints, %); ``variant`` / ``settings`` as in
    :func:`fit`. Returns a JSON-ready dict: the agreeing
    count, the largest relative and absolute differences, every parameter, the rows and limits of
    the fit, and per test set both jsons' avg RRMSE and their difference (points)."""
    tool = vector_from_params(tool_theta) if isinstance(tool_theta, PTMParams) else np.asarray(tool_theta, np.float64)
    theta, rep = fit(sweeps, config, variant, settings)
    table = compare_params(rep.params, tool)
    disagree = [r for r in table if not r["agrees"]]
    nonzero = [r for r in table if r["tool"] != 0 and abs(r["tool"]) > ABS_TOL]
    out = {
        "variant": variant if settings is None else "settings",
        "n_params": N_PARAMS,
        "n_agree": N_PARAMS - len(disagree),
        "disagree": [r["name"] for r in disagree],
        "max_rel_diff": max((r["rel_diff"] for r in nonzero), default=0.0),
        "max_rel_diff_param": max(nonzero, key=lambda r: r["rel_diff"])["name"] if nonzero else None,
        "max_abs_diff": max(r["abs_diff"] for r in table),
        "params": table,
        "rows": {str(k): list(v) for k, v in rep.rows.items()},
        "readings_kept": {str(k): list(v) for k, v in rep.readings.items()},
        "poses_dropped": rep.poses_dropped,
        "safe_upper_torque_limit": rep.safe_upper.tolist(),
        "safe_lower_torque_limit": rep.safe_lower.tolist(),
        "settings": rep.settings._asdict(),
        "test": {},
    }
    tool_p = params_from_vector(tool)
    for name, s in (test_sets or {}).items():
        a = 100 * float(np.mean(np.asarray(rrmse(mlse4pol.ptm_predict(theta, s.q, s.u), s.tau, s.mask))))
        b = 100 * float(np.mean(np.asarray(rrmse(mlse4pol.ptm_predict(tool_p, s.q, s.u), s.tau, s.mask))))
        out["test"][name] = {"reproduced_avg_rrmse": a, "tool_json_avg_rrmse": b, "difference": a - b}
    return out


__all__ = ["FIT_METHODS", "N_PARAMS", "ToolFitReport", "ToolFitSettings", "compare_params", "filtered_pose", "fit",
           "gravity_support", "json_vector", "parameter_names", "params_from_vector", "reproduction_report",
           "settings_from_config", "vector_from_params"]
