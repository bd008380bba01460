"""One set of measurements for real and simulated MTMs, and the twin MTM's constants derived
from the real arms' measurements.

Torque model (paper eq. 4-6): tau(q, u) = g(q) + eps_c(q) + (2u - 1) d(q) + e, with e the part of
a measurement that does not repeat from one visit of a configuration to the next. Per joint:

- ``rms_tau``: RMS of the measured tau on the training grid ``uniform/N4``;
- ``rms_d``: RMS of d = (tau(u_j = 1) - tau(u_j = 0)) / 2 over the configuration pairs of the
  grid (every configuration is recorded twice, once on the way out and once on the way back;
  a pair is a mutual nearest neighbour in q within ``PAIR_TOL_DEG``, :func:`pair_visits`) whose
  u_j differ. Two visits: the measured RMS is sqrt(rms(d_true)^2 + std(e)^2 / 2);
- ``visit_std``: sqrt(2) x RMS of the paired d beyond a quartic of the joint's own angle, the
  per-visit std of e (:func:`visit_std`);
- ``beyond_basis_valid``: RRMSE per joint on the validation split of the MLSE4POL model (eq. 20)
  fitted by least squares on the grid (order and ridge chosen on validation from
  :data:`pkd_jax.teacher.mlse4pol.ORDERS` x :data:`~pkd_jax.teacher.mlse4pol.RIDGES`, as
  :func:`pkd_jax.teacher.mlse4pol.identify_on_valid`): the part the basis does not fit plus the
  non-repeatable part, sqrt(R^2 + std(e)^2) / RMS(tau) (on a real arm also the error of
  identifying the basis from the grid); ``json_ptm_valid``: the same for a dVRK ``gc-*.json``.

What the twin's derivation reads of a real arm (:data:`DERIVATION_KEYS`) is computed from the
training grid and the validation split alone; :func:`measure_real` also scores the fitted and the
json PTM on the arm's test splits (``beyond_basis``, ``json_ptm``), for reporting only:
:func:`derive_twin` keeps :data:`DERIVATION_KEYS` of every arm and nothing else.

:func:`derive_twin` solves, per joint, for the twin's friction scale c_j, coupling amplitude b_j
and per-visit std s_j (targets: the real arms' mean ratios, :func:`targets`); the replay of the
real-arm protocol is :mod:`pkd_jax.studies.twin.replay`.
"""
from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from pkd_jax.arms import sim, twin
from pkd_jax.arms.friction import magnitude
from pkd_jax.arms.mtm import MTM_FRICTION
from pkd_jax.arms.recorded_grid import SimSets
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.sampling import grid_configurations, sample_q, sample_u
from pkd_jax.core.types import Samples
from pkd_jax.recordings.dfnn4gcc import ArmData
from pkd_jax.recordings.splits import pick_splits
from pkd_jax.teacher.mlse4pol import DEGREE, ORDERS, RIDGES, PTMParams, design_matrix, from_dvrk_json, ptm_predict

PAIR_TOL_DEG = 3.0
"""Two grid rows are one configuration visited twice if they are mutual nearest neighbours in q
and no joint differs by more than this (the recorded pairs differ by <= 2.2 deg on the shared arms)."""
VALID_MIN_ROWS = 100
"""A real arm's validation split sets the outside-the-basis target only with at least this many rows
(MTMR_28002's random/N10 does not)."""
BASIS_RULES = ("best", "grid")
"""A real arm's per-joint outside-the-basis target on validation. "best" (default): the lower RRMSE of
the grid's least-squares fit and the arm's dVRK json PTM, an upper bound on what the basis cannot
fit (the real grid fits are 9-18 points worse than the json PTM on validation, docs/twin.md).
"grid": the least-squares fit alone."""
C_RANGE = (0.05, 20.0)
"""Search range of the twin's per-joint friction scale."""
DERIVATION_KEYS = ("d_ratio", "visit_ratio", "valid_rows", "beyond_basis_valid", "json_ptm_valid")
"""The quantities of a real arm's measurement that :func:`derive_twin` reads: the first two from
the training grid, the others from the validation split. No test-split number is among them."""


# ------------------------------------------------------------------------------ measurements
def pair_visits(q, tol_deg: float = PAIR_TOL_DEG) -> tuple[np.ndarray, np.ndarray]:
    """(a, b): the rows a < b of ``q`` that are one configuration visited twice, i.e. mutual
    nearest neighbours in q (degrees) with no joint further apart than ``tol_deg``. ValueError
    if no pair is found."""
    qd = np.degrees(np.asarray(q, np.float64))
    _, idx = cKDTree(qd).query(qd, k=2)
    i = np.arange(len(qd))
    nn = np.where(idx[:, 1] == i, idx[:, 0], idx[:, 1])   # exact duplicates come in either order
    a = i[(nn[nn] == i) & (i < nn) & (np.abs(qd - qd[nn]).max(1) <= tol_deg)]
    if a.size == 0:
        raise ValueError(f"no configuration of the grid is visited twice (within {tol_deg} deg)")
    return a, nn[a]


def _paired_d(u, tau, a, b) -> np.ndarray:
    u, tau = np.asarray(u, np.float64), np.asarray(tau, np.float64)
    diff = u[a] != u[b]
    sign = np.where(u[a] > u[b], 1.0, -1.0)
    return np.where(diff, sign * (tau[a] - tau[b]) / 2, np.nan)


def paired_d(q, u, tau, tol_deg: float = PAIR_TOL_DEG) -> np.ndarray:
    """(P, n) d = (tau(u_j=1) - tau(u_j=0)) / 2 of every pair of visits of one configuration
    (:func:`pair_visits`), NaN where joint j has the same direction in both visits."""
    return _paired_d(u, tau, *pair_visits(q, tol_deg))


def _design(q, u, degree: int) -> np.ndarray:
    """The teacher's regressor rows (:func:`pkd_jax.teacher.mlse4pol.design_matrix`) with every
    joint's polynomials of order ``degree``."""
    return design_matrix(q, u, [degree] * np.shape(q)[1])


def _rrmse(pred, tau) -> np.ndarray:
    """:func:`pkd_jax.core.metrics.rrmse` in float64: the derivation's scans compare the RRMSE of
    fits that differ in the 4th digit, below float32's resolution of a sum over 10^4 rows."""
    with jax.enable_x64(True):
        return np.asarray(rrmse(jnp.asarray(pred, jnp.float64), jnp.asarray(tau, jnp.float64)))


class LsqPTM(NamedTuple):
    """Least-squares MLSE4POL fits on fixed (train, valid) configurations for many targets."""

    solvers: list        # per (order, ridge): (order, ridge, scale, cho factor, A_train^T scaled)
    a_valid: dict        # order -> design of the validation rows
    n: int


def lsq_ptm(train: Samples, valid: Samples) -> LsqPTM:
    """The normal equations of every (order, ridge) of ``ORDERS`` x ``RIDGES`` factored once
    (rows with mask 0 dropped). :func:`pkd_jax.teacher.mlse4pol.identify_on_valid` makes the
    same choice for one target; the twin's derivation solves for hundreds of targets on the same
    configurations, so the design and its factors are built once here."""
    import scipy.linalg as sl

    tk, vk = np.asarray(train.mask) > 0, np.asarray(valid.mask) > 0
    solvers, a_valid = [], {}
    for deg in ORDERS:
        a = _design(np.asarray(train.q)[tk], np.asarray(train.u)[tk], deg)
        scale = np.maximum(np.linalg.norm(a, axis=0), 1e-12)
        an = a / scale
        gram = an.T @ an
        a_valid[deg] = _design(np.asarray(valid.q)[vk], np.asarray(valid.u)[vk], deg)
        for ridge in RIDGES:
            solvers.append((deg, ridge, scale, sl.cho_factor(gram + ridge * np.eye(len(scale))), an.T))
    return LsqPTM(solvers, a_valid, int(np.asarray(train.q).shape[1]))


def fit_on_valid(fits: LsqPTM, tau_train, tau_valid) -> tuple[np.ndarray, dict]:
    """(coefficients, info): the (order, ridge) with the lowest mean validation RRMSE."""
    import scipy.linalg as sl

    best = None
    for deg, ridge, scale, cho, at in fits.solvers:
        x = sl.cho_solve(cho, at @ np.asarray(tau_train, np.float64).reshape(-1)) / scale
        err = _rrmse((fits.a_valid[deg] @ x).reshape(-1, fits.n), np.asarray(tau_valid, np.float64))
        if best is None or err.mean() < best[0]:
            best = (err.mean(), x, {"degree": deg, "ridge": ridge, "valid_rrmse": err})
    return best[1], best[2]


def to_params(x: np.ndarray, n: int) -> PTMParams:
    """The coefficient vector of :func:`fit_on_valid` as PTMParams (float32)."""
    p1 = DEGREE + 1
    k = x.size - 2 * n * p1
    f32 = lambda z: jnp.asarray(z, jnp.float32)
    return PTMParams(f32(x[:k]), f32(x[k:k + n * p1].reshape(n, p1)), f32(x[k + n * p1:].reshape(n, p1)))


def predict(x: np.ndarray, q, u, degree: int) -> np.ndarray:
    q = np.asarray(q, np.float64)
    return (_design(q, u, degree) @ x).reshape(q.shape)


def visit_std(q, d) -> np.ndarray:
    """Per joint sqrt(2) x RMS of the paired d (:func:`paired_d`, rows of ``q``) beyond a quartic
    of the joint's own angle (the MLSE4POL form of the direction part, (P+ - P-) / 2): the
    part of d that changes from pair to pair, taken as the per-visit std of the holding torque
    (two visits per pair; an upper bound where d has structure the quartic misses)."""
    q = np.asarray(q, np.float64)
    out = np.zeros(q.shape[1])
    for j in range(q.shape[1]):
        ok = np.isfinite(d[:, j])
        v = q[ok, j:j + 1] ** np.arange(DEGREE + 1)
        coef, *_ = np.linalg.lstsq(v, d[ok, j], rcond=None)
        out[j] = np.sqrt(2 * np.mean((d[ok, j] - v @ coef) ** 2))
    return out


def measure(train: Samples, valid: Samples, report: dict | None = None) -> dict:
    """The per-joint quantities of the module docstring (ratios are fractions, torques N*m) from
    the grid ``train`` and the validation split ``valid``; ``report`` (name -> Samples): splits
    on which the grid's least-squares PTM is also scored (``beyond_basis``), for reporting."""
    a, b = pair_visits(train.q)
    d = _paired_d(train.u, train.tau, a, b)
    tau = np.asarray(train.tau, np.float64)[np.asarray(train.mask) > 0]
    rms_tau = np.sqrt((tau ** 2).mean(0))
    rms_d = np.sqrt(np.nanmean(d ** 2, 0))
    x, info = fit_on_valid(lsq_ptm(train, valid), tau, np.asarray(valid.tau)[np.asarray(valid.mask) > 0])
    beyond = {k: _rrmse(predict(x, s.q, s.u, info["degree"]), np.asarray(s.tau, np.float64)).tolist()
              for k, s in (report or {}).items()}
    vs = visit_std(np.asarray(train.q)[a], d)
    return {"rms_tau": rms_tau.tolist(), "rms_d": rms_d.tolist(), "d_ratio": (rms_d / rms_tau).tolist(),
            "visit_std": vs.tolist(), "visit_ratio": (vs / rms_tau).tolist(),
            "pairs_per_joint": np.isfinite(d).sum(0).tolist(), "valid_rows": int(np.asarray(valid.mask).sum()),
            "beyond_basis_valid": info["valid_rrmse"].tolist(), "beyond_basis": beyond,
            "ptm_lsq": {"degree": info["degree"], "ridge": info["ridge"]}, "theta": x}


# ------------------------------------------------------------------------------ real arms
def real_arm_dirs(data_dir, names=None) -> list[Path]:
    """The arm folders (``<ARM>_<SN>`` with ``real/``) of ``data_dir``, or the ones named."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"--data {data_dir}: not a folder")
    found = sorted(p for p in data_dir.iterdir() if (p / "real").is_dir())
    if not found:
        raise FileNotFoundError(f"--data {data_dir}: no arm folder (<ARM>_<SN>/real/) in it")
    if names:
        known = {p.name: p for p in found}
        bad = [n for n in names if n not in known]
        if bad:
            raise ValueError(f"--arm {bad[0]!r} is not an arm of {data_dir} (its arms: {sorted(known)})")
        found = [known[n] for n in names]
    return found


def json_ptm_rrmse(arm: ArmData, names) -> dict | None:
    """Per split of ``names``: the per-joint RRMSE of the arm's dVRK json PTM (None without a json)."""
    if arm.gc_json is None:
        return None
    theta = from_dvrk_json(arm.gc_json)
    out = {}
    for k in names:
        s = arm.splits[k]
        keep = np.asarray(s.mask) > 0
        pred = np.asarray(ptm_predict(theta, jnp.asarray(s.q), jnp.asarray(s.u)), np.float64)
        out[k] = _rrmse(pred[keep], np.asarray(s.tau, np.float64)[keep]).tolist()
    return out


def measure_real(arm: ArmData) -> dict:
    """:func:`measure` of one real arm: grid ``uniform/N4`` and the validation split of
    :func:`pkd_jax.recordings.splits.pick_splits` (an arm in the older layout, MTMR_28002:
    its smallest random split, N10; no json). Also, for reporting, the least-squares and the
    json PTM's RRMSE on the validation and every test split (``beyond_basis``, ``json_ptm``)."""
    valid, tests = pick_splits(arm.splits)
    res = measure(arm.splits["uniform/N4"], arm.splits[valid], {k: arm.splits[k] for k in [valid] + tests})
    js = json_ptm_rrmse(arm, [valid] + tests)
    res.update(valid_split=valid, test_splits=tests, json_ptm=js, json_ptm_valid=None if js is None else js[valid])
    return res


def derivation_inputs(real: dict) -> dict:
    """Per arm the :data:`DERIVATION_KEYS` of its measurement (:func:`measure_real`): what the
    twin's derivation may read (training grid and validation split)."""
    missing = [(a, k) for a, r in real.items() for k in DERIVATION_KEYS if k not in r]
    if missing:
        raise ValueError(f"real arm {missing[0][0]!r}: its measurement lacks {missing[0][1]!r}")
    return {a: {k: r[k] for k in DERIVATION_KEYS} for a, r in real.items()}


def basis_target(r: dict, rule: str = "best") -> list:
    """One real arm's per-joint outside-the-basis target on its validation split (:data:`BASIS_RULES`)."""
    if rule not in BASIS_RULES:
        raise ValueError(f"unknown outside-the-basis rule {rule!r}; choose one of {BASIS_RULES}")
    grid = np.asarray(r["beyond_basis_valid"], np.float64)
    if rule == "best" and r.get("json_ptm_valid") is not None:
        return np.minimum(grid, np.asarray(r["json_ptm_valid"], np.float64)).tolist()
    return grid.tolist()


def measure_sim(sets: SimSets) -> dict:
    """:func:`measure` of a simulated arm, on the same splits as a real one (grid, valid, test)."""
    res = measure(sets.train, sets.valid, {"valid": sets.valid, "test": sets.test, "test_noiseless": sets.test_clean})
    res["valid_split"] = "valid"
    return res


def targets(real: dict, rule: str = "best") -> dict:
    """The twin's targets, per joint: the mean over the real arms of rms_d / rms_tau and of the
    per-visit std / rms_tau (training grid), and of the outside-the-basis target (:func:`basis_target`,
    ``rule``) on the validation split (arms with >= VALID_MIN_ROWS validation rows). Reads only
    :data:`DERIVATION_KEYS` of each arm."""
    real = derivation_inputs(real)
    arms = list(real)
    big = [a for a in arms if real[a]["valid_rows"] >= VALID_MIN_ROWS]
    if not big:
        raise ValueError(f"no real arm has a validation split of >= {VALID_MIN_ROWS} rows: {arms}")
    mean = lambda k, names: np.mean([real[a][k] for a in names], 0).tolist()
    per_arm = {a: basis_target(real[a], rule) for a in big}
    return {"d_ratio": mean("d_ratio", arms), "visit_ratio": mean("visit_ratio", arms), "arms": arms,
            "beyond_basis_valid": np.mean(list(per_arm.values()), 0).tolist(), "beyond_basis_arms": big,
            "beyond_basis_rule": rule, "beyond_basis_valid_per_arm": per_arm}


class _Truth(NamedTuple):
    """Noiseless terms of the ideal arm on the grid (first m rows) and a validation set."""

    q: np.ndarray
    sgn: np.ndarray        # 2u - 1
    g: np.ndarray
    eps_c: np.ndarray
    h: np.ndarray          # the coupling shape h_j(q) (pkd_jax.arms.twin)
    m: int
    fits: LsqPTM
    pairs: np.ndarray      # grid rows of the first visit of each pair, and whether u differs
    diff: np.ndarray


def _measured(tr: _Truth, c, b, vis_ratio):
    """(s, d ratio, outside-the-basis ratio, rms d) per joint expected when the twin (friction x c,
    coupling amplitude b, per-visit std s = vis_ratio x measured rms_tau) is measured as a real arm."""
    fr = MTM_FRICTION._replace(f0=MTM_FRICTION.f0 * c, mu=MTM_FRICTION.mu * c)
    load = tr.g + tr.eps_c + b * tr.h
    d = magnitude(fr, tr.q, load, xp=np)
    tau = load + tr.sgn * d
    _, info = fit_on_valid(tr.fits, tau[:tr.m], tau[tr.m:])
    t0, tv0 = np.sqrt((tau[:tr.m] ** 2).mean(0)), np.sqrt((tau[tr.m:] ** 2).mean(0))
    s2 = vis_ratio ** 2 * t0 ** 2 / (1 - vis_ratio ** 2)
    dp = np.where(tr.diff, d[tr.pairs], np.nan)
    dd = np.sqrt(np.nanmean(dp ** 2, 0))
    rr = info["valid_rrmse"] * tv0
    return np.sqrt(s2), np.sqrt(dd ** 2 + s2 / 2) / np.sqrt(t0 ** 2 + s2), np.sqrt(rr ** 2 + s2) / np.sqrt(tv0 ** 2 + s2), dd


def _ones(m: int):
    return jnp.ones((m,), jnp.float32)


def _truth(ideal: sim.SimArm, idx, u, key, n_valid: int) -> _Truth:
    q_tr = jnp.asarray(grid_configurations(ideal.limits)[np.asarray(idx)], jnp.float32)
    q_v = sample_q(key, n_valid, ideal.limits)
    u_v = sample_u(jax.random.fold_in(key, 1), n_valid, ideal.n)
    q_all = jnp.concatenate([q_tr, q_v])
    g, eps_c, _ = (np.asarray(x, np.float64) for x in sim.static_terms(ideal, q_all))
    u = np.asarray(u, np.float64)
    m = len(q_tr)
    fits = lsq_ptm(Samples(q_tr, jnp.asarray(u), q_tr, _ones(m)), Samples(q_v, u_v, q_v, _ones(n_valid)))
    a, b = pair_visits(q_tr)
    sgn = 2 * np.concatenate([u, np.asarray(u_v)]) - 1
    q64 = np.asarray(q_all, np.float64)
    h = twin.coupled_torque(q64, twin.Coupling(np.ones(ideal.n), *twin.coupling_shape(ideal.n)), xp=np)
    return _Truth(q64, sgn, g, eps_c, h, m, fits, a, u[a] != u[b])


def _scan(tr, c, b, vr, which: int, target, grid) -> np.ndarray:
    """Per joint the value of ``grid`` (all joints at once) whose measured ratio ``which`` is
    closest (in log) to ``target``; c (which = 1) or b (which = 2) is the scanned one."""
    got = np.stack([_measured(tr, c if which == 2 else x, x if which == 2 else b, vr)[which] for x in grid])
    pick = np.argmin(np.abs(np.log(got / target)), 0)
    return np.stack(grid)[pick, np.arange(len(target))]


def derive_twin(ideal: sim.SimArm, real: dict, idx, u, key: jax.Array, n_valid: int = 2000, points: int = 17,
                rule: str = "best") -> dict:
    """Per joint the friction scale c_j, the amplitude b_j (N*m) of the multi-joint cable term
    and the per-visit std s_j (N*m) of the twin (:mod:`pkd_jax.arms.twin`) such that, measured
    like a real arm, it has the real arms' mean per-visit std / rms_tau, rms_d / rms_tau and
    outside-the-basis RRMSE on validation (:func:`targets`): s from the first; then alternately b
    (all joints at once on a log grid relative to each joint's RMS torque, then around each
    pick) and c (the same). ``real``: arm -> its measurement, of which only
    :data:`DERIVATION_KEYS` are read (grid and validation split; never a test split); ``idx, u``:
    the grid pattern (:func:`grid_pattern`) of the simulated grid; ``rule``: how a real arm's
    outside-the-basis target is measured (:data:`BASIS_RULES`)."""
    tg = targets(derivation_inputs(real), rule)
    tr = _truth(ideal, idx, u, key, n_valid)
    n = ideal.n
    vr, rho_d, rho_r = (np.asarray(tg[x]) for x in ("visit_ratio", "d_ratio", "beyond_basis_valid"))
    t_rms = np.sqrt(((tr.g + tr.eps_c)[:tr.m] ** 2).mean(0))
    c, b = np.ones(n), np.zeros(n)
    for rnd in range(2):
        fb = np.geomspace(0.01, 10.0, points) if rnd == 0 else np.geomspace(0.8, 1.25, points)
        fc = np.geomspace(*C_RANGE, points) if rnd == 0 else np.geomspace(0.8, 1.25, points)
        b = _scan(tr, c, b, vr, 2, rho_r, [x * t_rms if rnd == 0 else x * b for x in fb])
        c = _scan(tr, c, b, vr, 1, rho_d, [np.full(n, x) if rnd == 0 else x * c for x in fc])
    s, dr, br, dd = _measured(tr, c, b, vr)
    return {"friction_scale": c.tolist(), "coupling_amp": b.tolist(), "visit_std": s.tolist(),
            "rms_d_true": dd.tolist(), "expected_d_ratio": dr.tolist(), "expected_beyond_basis_valid": br.tolist(),
            "targets": tg}
