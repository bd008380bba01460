"""The dVRK json to export, chosen so that it cannot lose to the tool's own json where it is chosen.

An unweighted fit of a model (:func:`pkd_jax.deploy.dvrk_json.fit_mlse4pol`) can lose to the
tool's json on measured rows: the metric (per-joint RRMSE, averaged over joints) weighs joint j
by 1 / mean(tau_j^2), the N*m least squares weighs the large-torque joints hundreds of times
more. :func:`fit_towards` is the eq. 20 fit in the metric's weights (1 / rms_j^2), penalised
towards a reference json, and :func:`choose_export` picks among such fits and the tool's json
unchanged on a selection split, so that the exported json is never worse than the tool's there;
given the tool json's console (:mod:`pkd_jax.deploy.console`: the velocity blend and clamp the
dVRK console applies) it chooses by the console's ``eq20``, ``rest`` and ``moving`` outputs,
none worse than the tool's. :func:`safe_limits` gives the json's safe torque limits by the
tool's rule, :func:`max_difference` says how far two jsons part over the console's whole travel,
and :func:`fall_back_outside` returns joints that part too far there to the tool's polynomials.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.sampling import sample_q
from pkd_jax.core.types import JointLimits, Samples
from pkd_jax.deploy.console import MODES, Console, mode_output, weight
from pkd_jax.deploy.dvrk_json import DOF, PredictBoth, check_limits, predict_host
from pkd_jax.teacher.mlse4pol import DEGREE, PTMParams, design_matrix, gravity_regressor
from pkd_jax.teacher.mtm_basis import N_GRAVITY

N_UNKNOWNS = N_GRAVITY + 2 * DOF * (DEGREE + 1)
"""70 unknowns of eq. 20: theta_g (shared by both directions), theta_pos (6 x 5), theta_neg (6 x 5)."""
EXPORT_LAMS = tuple(float(10.0 ** e) for e in np.arange(-8.0, 2.01, 0.5))
"""Penalty weights :func:`choose_export` tries (dimensionless, see :func:`fit_towards`), half a
decade apart: from the plain weighted least squares (1e-8; at 1e-4 a far reference still pulls
on the weakly determined high-order coefficients) to nearly the reference (1e2). Cheap: one
70 x 70 eigendecomposition per (mix, orders), then per lam a product with it and one prediction
of the selection rows."""
EXPORT_MIXES = (0.0, 0.5, 1.0)
"""Shares of the measured training rows in the targets :func:`choose_export` tries (0: the
model's torques only, 1: the measured rows only)."""
EXPORT_DEGREE_SETS = (None, (DEGREE,) * DOF)
"""Per-joint polynomial orders :func:`choose_export` tries: None for the template's (the
caller's ``template_degrees``), then 4 everywhere."""
UNEXCITED = 1e-12
"""A coefficient whose column of the weighted design has a squared norm below this fraction of
the largest is not determined by the targets (e.g. the polynomial of a joint whose rows are all
masked): :func:`fit_towards` keeps it at the reference instead of dividing by ~0."""
SCORE_TIE = 1e-12
"""Selection scores (avg RRMSE, a fraction) closer than this are a tie in :func:`choose_export`,
which the tool's json wins: float64 rounding of a score is ~1e-16, so a fit that equals the tool
up to rounding does not replace it."""
_CHUNK_POSES = 8192
"""Poses per design-matrix chunk while the normal equations are summed (bounds the memory)."""
_EIG_CUTOFF = N_UNKNOWNS * np.finfo(np.float64).eps
"""Eigenvalues of the scaled normal matrix (unit diagonal) below this fraction of the largest
count as 0 (numpy's lstsq default), so lam = 0 gives the least-squares fit nearest theta_ref."""


def _theta64(theta: PTMParams, who: str) -> np.ndarray:
    """theta as the (70,) float64 vector x = (theta_g, theta_pos.ravel(), theta_neg.ravel()) of
    :func:`pkd_jax.teacher.mlse4pol.design_matrix`."""
    parts = [np.asarray(t, np.float64) for t in theta]
    want = ((N_GRAVITY,), (DOF, DEGREE + 1), (DOF, DEGREE + 1))
    if len(parts) != 3:
        raise ValueError(f"{who}: theta must be (theta_g, theta_pos, theta_neg), got {len(parts)} arrays")
    for name, a, s in zip(PTMParams._fields, parts, want):
        if a.shape != s:
            raise ValueError(f"{who}: {name} has shape {a.shape}, the dVRK MLSE4POL model has {s}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{who}: {name} contains NaN or inf")
    return np.concatenate([parts[0], parts[1].reshape(-1), parts[2].reshape(-1)])


def _params64(x: np.ndarray) -> PTMParams:
    """The (70,) vector back as float64 PTMParams (numpy arrays, never float32)."""
    p = DOF * (DEGREE + 1)
    x = np.array(x, np.float64)
    return PTMParams(x[:N_GRAVITY], x[N_GRAVITY:N_GRAVITY + p].reshape(DOF, DEGREE + 1),
                     x[N_GRAVITY + p:].reshape(DOF, DEGREE + 1))


def _orders(degrees, who: str) -> np.ndarray:
    """(6,) int polynomial orders (None: 4 everywhere), each in 0..4."""
    if degrees is None:
        return np.full(DOF, DEGREE)
    deg = np.asarray(degrees).reshape(-1)
    if deg.size != DOF or np.any(deg < 0) or np.any(deg > DEGREE) or np.any(deg != np.round(deg)):
        raise ValueError(f"{who}: degrees must be {DOF} integers in 0..{DEGREE}, got {list(np.ravel(degrees))}")
    return deg.astype(int)


def _in_order(deg: np.ndarray) -> np.ndarray:
    """(70,) bool: theta_g and, per joint and direction, the coefficients of power <= deg[j]."""
    cols = (np.arange(DEGREE + 1)[None, :] <= deg[:, None]).reshape(-1)
    return np.concatenate([np.ones(N_GRAVITY, bool), cols, cols])


def _row_weights(w, n: int, who: str) -> np.ndarray:
    """(N, 6) float64 weights from a row mask (N,) or a per-joint mask (N, 6)."""
    w = np.asarray(w, np.float64)
    if w.shape == (n,):
        w = np.repeat(w[:, None], DOF, axis=1)
    elif w.shape != (n, DOF):
        raise ValueError(f"{who}: weights must have shape ({n},) or ({n}, {DOF}), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"{who}: weights must be finite and >= 0")
    return w


def _rows(q, u, tau, w, who: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(q, u, tau, w) as float64 (N, 6) arrays, rows of weight 0 dropped, tau 0 where its weight is 0
    (so padding or masked values, NaN included, cannot reach a fit or a score)."""
    q, u, tau = (np.asarray(a, np.float64) for a in (q, u, tau))
    if q.ndim != 2 or q.shape[1] != DOF or u.shape != q.shape or tau.shape != q.shape:
        raise ValueError(f"{who}: q, u, tau must share a shape (N, {DOF}); got {q.shape}, {u.shape}, {tau.shape}")
    w = _row_weights(w, len(q), who)
    keep = w.any(axis=1)
    q, u, tau, w = q[keep], u[keep], tau[keep], w[keep]
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(u))):
        raise ValueError(f"{who}: q or u contains NaN or inf on a row of weight > 0")
    if not np.all(np.isfinite(tau[w > 0])):
        raise ValueError(f"{who}: tau contains NaN or inf where its weight is > 0")
    return q, u, np.where(w > 0, tau, 0.0), w


def _check_rms(rms, who: str) -> np.ndarray:
    rms = np.asarray(rms, np.float64)
    if rms.shape != (DOF,) or not np.all(np.isfinite(rms)) or np.any(rms <= 0):
        raise ValueError(f"{who}: rms must be {DOF} finite numbers > 0 (N*m per joint), got {rms.tolist()}")
    return rms


def _normal_equations(q, u, tau, w, rms) -> tuple[np.ndarray, np.ndarray]:
    """(H, c) = (A^T W A, A^T W tau) / sum(w) of one block, W = w_ij / rms_j^2, A the eq. 20 rows
    (float64, summed over chunks of poses)."""
    wr = w / rms[None, :] ** 2
    h, c = np.zeros((N_UNKNOWNS, N_UNKNOWNS)), np.zeros(N_UNKNOWNS)
    for i in range(0, len(q), _CHUNK_POSES):
        a = design_matrix(q[i:i + _CHUNK_POSES], u[i:i + _CHUNK_POSES])
        aw = a * wr[i:i + _CHUNK_POSES].reshape(-1)[:, None]
        h += a.T @ aw
        c += aw.T @ tau[i:i + _CHUNK_POSES].reshape(-1)
    total = w.sum()
    return h / total, c / total


def _solver(x_ref: np.ndarray, h: np.ndarray, c: np.ndarray, deg: np.ndarray) -> Callable[[float], np.ndarray]:
    """lam -> argmin over x of x^T H x - 2 c^T x + lam ||D (x - x_ref')||^2, D^2 = diag(H), x_ref' the
    reference with the coefficients above ``deg`` zeroed (those and unexcited ones fixed)."""
    x0 = np.where(_in_order(deg), x_ref, 0.0)
    d2 = np.diag(h).copy()
    free = _in_order(deg) & (d2 > UNEXCITED * d2.max())
    if not free.any():
        return lambda lam: x0.copy()
    d = np.sqrt(d2[free])
    hn = h[np.ix_(free, free)] / np.outer(d, d)                 # unit diagonal
    bn = (c - h @ x0)[free] / d
    ev, vec = np.linalg.eigh(hn)
    proj = vec.T @ bn
    cut = _EIG_CUTOFF * ev.max()                                # ev.max() >= 1: unit diagonal

    def solve(lam: float) -> np.ndarray:
        if lam == np.inf:
            return x0.copy()
        s = ev + lam
        inv = np.zeros_like(s)
        inv[s > cut] = 1.0 / s[s > cut]
        x = x0.copy()
        x[free] += (vec @ (inv * proj)) / d
        return x
    return solve


def _check_lam(lam, who: str) -> float:
    lam = float(lam)
    if np.isnan(lam) or lam < 0:
        raise ValueError(f"{who}: lam must be >= 0 (inf: the reference), got {lam}")
    return lam


def fit_towards(theta_ref: PTMParams, targets: Sequence[tuple], rms, lam: float,
                degrees: Sequence[int] | None = None) -> PTMParams:
    """The eq. 20 parameters fitted to ``targets`` in the weights of avg RRMSE, penalised towards
    a reference json ``theta_ref`` (e.g. the dVRK tool's):

        min_delta  sum_b share_b / S_b sum_ij w_bij (A_ij (theta_ref + delta) - tau_bij)^2 / rms_j^2
                   + lam ||D delta||^2,

    eq. 20, tau(q, u) = g dpsi/dq(q) theta_g + u P(q; theta_pos) + (1 - u) P(q; theta_neg), in its
    regressor rows A_ij (:func:`pkd_jax.teacher.mlse4pol.design_matrix`, float64), delta =
    (delta_g (10, shared by both directions), delta_pos (6 x 5), delta_neg (6 x 5)).

    ``targets`` is a sequence of blocks ``(q, u, tau, w, share)``: q, u, tau (N, 6) (rad, {0, 1},
    N*m), w a row mask (N,) or a per-joint mask (N, 6), ``share`` the block's total weight (e.g.
    the model's torques and measured rows mixed as (1 - m, m); shares are normalised to sum 1, a
    block of share 0 is ignored). S_b = sum_ij w_bij (a row mask counts once per joint), so each
    block enters as a weighted mean. Weights: joint j's squared error is divided by rms_j^2,
    ``rms`` (6,) the per-joint RMS of measured torque (N*m), because avg RRMSE weighs joint j by
    1 / mean(tau_j^2); the N*m least squares of :func:`fit_mlse4pol` instead weighs the joints
    2 and 3 of an MTM (RMS ~0.3-0.5 N*m) 300-1000 times more than joints 1, 5, 6 (~0.015-0.04).
    With one block of measured rows and rms from those rows the data term is the mean over joints
    of RRMSE_j^2.

    D is diagonal with D_kk^2 = H_kk, H the data term's Hessian (the squared column norms of the
    weighted design): lam ||D delta||^2 charges moving coefficient k by delta_k what the data
    term would rise by if that coefficient alone moved, in the data term's own units (relative
    squared error), so lam is dimensionless and the same grid fits every arm and unit. lam -> 0
    is the plain weighted least squares (the solution nearest theta_ref in D's metric where the
    targets leave directions undetermined); lam = inf returns theta_ref. Coefficients whose
    column has no weight (H_kk below ``UNEXCITED`` of the largest, e.g. a joint masked 0 in every
    row) stay at theta_ref.

    ``degrees`` (per joint, 0..4; None: 4 everywhere) limits the polynomial orders: a joint's
    coefficients above ``degrees[j]`` are set to 0 in both directions (not kept at theta_ref's
    values: a lowered order means that polynomial, e.g. the dVRK "1POL" joints, and the console
    evaluates every coefficient written); the others are fitted, pulled towards theta_ref's values.
    So lam = inf returns theta_ref exactly (float64) when ``degrees`` is None or not below
    theta_ref's orders, else theta_ref with those coefficients zeroed.

    Returns float64 numpy arrays (never float32). Raises ValueError for theta_ref of the wrong
    shape or not finite, targets of the wrong shapes or with NaN / inf where weighted, negative
    weights or shares, no weight at all, rms not 6 numbers > 0, lam < 0 or NaN, bad degrees.
    """
    who = "fit_towards"
    x_ref = _theta64(theta_ref, who)
    rms = _check_rms(rms, who)
    lam = _check_lam(lam, who)
    deg = _orders(degrees, who)
    blocks = []
    for b, block in enumerate(targets):
        if len(block) != 5:
            raise ValueError(f"{who}: target block {b} must be (q, u, tau, w, share), has {len(block)} entries")
        q, u, tau, w, share = block
        share = float(share)
        if not np.isfinite(share) or share < 0:
            raise ValueError(f"{who}: target block {b} has share {share}; shares must be finite and >= 0")
        rows = _rows(q, u, tau, w, f"{who}: target block {b}")
        if share > 0 and not rows[3].sum() > 0:
            raise ValueError(f"{who}: target block {b} has share {share} but no row of weight > 0")
        if share > 0:
            blocks.append((rows, share))
    if not blocks:
        raise ValueError(f"{who}: no target block has a share > 0")
    if lam == np.inf:
        return _params64(np.where(_in_order(deg), x_ref, 0.0))
    total = sum(s for _, s in blocks)
    h, c = np.zeros((N_UNKNOWNS, N_UNKNOWNS)), np.zeros(N_UNKNOWNS)
    for rows, share in blocks:
        hb, cb = _normal_equations(*rows, rms)
        h += share / total * hb
        c += share / total * cb
    return _params64(_solver(x_ref, h, c, deg)(lam))


def _regressor_parts(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(g dpsi/dq (N, 6, 10), per-joint Vandermonde (N, 6, 5)) in float64 for poses q (N, 6)."""
    q = np.asarray(q, np.float64)
    with jax.enable_x64(True):
        yg = np.asarray(gravity_regressor(jnp.asarray(q)), np.float64)
    return yg, q[..., None] ** np.arange(DEGREE + 1)


def _both64(x: np.ndarray, parts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """eq. 20 after positive and negative motion, (N, 6) each, float64, for the (70,) vector x."""
    yg, v = parts
    p = DOF * (DEGREE + 1)
    tg = yg @ x[:N_GRAVITY]
    tp = x[N_GRAVITY:N_GRAVITY + p].reshape(DOF, DEGREE + 1)
    tn = x[N_GRAVITY + p:].reshape(DOF, DEGREE + 1)
    return tg + np.einsum("njk,jk->nj", v, tp), tg + np.einsum("njk,jk->nj", v, tn)


def _scored_rows(s: Samples, who: str) -> tuple:
    """(u, tau, w, the RRMSE denominators sum w tau^2 per joint, the regressor parts) of the rows
    of ``s`` that a score is computed on; ValueError for a joint with nothing to score."""
    q, u, tau, w = _rows(s.q, s.u, s.tau, s.mask, who)
    den = (w * tau ** 2).sum(axis=0)
    if not np.all(den > 0):
        j = int(np.argmin(den > 0))
        raise ValueError(f"{who}: joint {j + 1} has no weighted nonzero torque to score RRMSE on")
    return u, tau, w, den, _regressor_parts(q)


def _scorer(s: Samples, who: str) -> Callable[[np.ndarray], np.ndarray]:
    """x -> per-joint RRMSE sqrt(sum w err^2 / sum w tau^2) (float64, a fraction) on the rows of ``s``."""
    u, tau, w, den, parts = _scored_rows(s, who)

    def score(x: np.ndarray) -> np.ndarray:
        tp, tn = _both64(x, parts)
        err = u * tp + (1 - u) * tn - tau
        return np.sqrt((w * err ** 2).sum(axis=0) / den)
    return score


MIN_SELECT_ROWS = 40
"""Selection rows (poses with any weight) :func:`choose_export` needs to choose anything but the
tool's json unchanged."""


def _summary(e: dict) -> dict:
    out = {k: e[k] for k in ("select_avg_rrmse", "select_rrmse")}
    if "select_console" in e:
        out["select_console"] = e["select_console"]
    return out


def _console_scorer(s: Samples, console: Console, export_limits, who: str) -> Callable[[np.ndarray, bool], dict]:
    """(x, is_tool) -> {mode: per-joint RRMSE (fraction)} of the console's output on the rows of
    ``s`` in each of :data:`pkd_jax.deploy.console.MODES`, the tool clamped by ``console``'s
    limits, any other json by ``export_limits`` ((lower, upper); None: the same)."""
    u, tau, w, den, parts = _scored_rows(s, who)
    other = console if export_limits is None else console._replace(
        lower=np.asarray(export_limits[0], np.float64), upper=np.asarray(export_limits[1], np.float64))

    def score(x: np.ndarray, tool: bool = False) -> dict:
        tp, tn = _both64(x, parts)
        c = console if tool else other
        return {m: np.sqrt((w * (mode_output(c, m, tp, tn, u) - tau) ** 2).sum(axis=0) / den) for m in MODES}
    return score


def choose_export(theta_tool: PTMParams, model_both: PredictBoth, train: Samples, select: Samples,
                  limits: JointLimits, *, lams: Sequence[float] = EXPORT_LAMS,
                  mixes: Sequence[float] = EXPORT_MIXES,
                  degree_sets: Sequence[Sequence[int] | None] = EXPORT_DEGREE_SETS,
                  template_degrees: Sequence[int] | None = None, n_poses: int = 20000,
                  seed: int = 0, console: Console | None = None, export_limits=None,
                  min_select_rows: int = MIN_SELECT_ROWS) -> tuple[PTMParams, dict]:
    """The dVRK json (eq. 20 parameters) to export for a learned model, chosen on the selection
    rows among fits towards the tool's json and the tool's json unchanged.

    eq. 20, tau(q, u) = g dpsi/dq(q) theta_g + u P(q; theta_pos) + (1 - u) P(q; theta_neg), is all
    the console runs, so a model reaches it only as an eq. 20 fit, and that fit can be worse than
    the tool's own json (``theta_tool``) on measured rows. Targets: the model's torques on
    ``n_poses`` poses drawn inside ``limits`` (:func:`pkd_jax.core.sampling.sample_q`, key
    ``seed``; ``model_both(q) -> (tau_pos, tau_neg)`` as in :func:`fit_mlse4pol`, both
    directions) and the measured training rows ``train`` (mask (N,) or (N, 6)); rms_j the RMS of
    ``train``'s measured torque per joint (masked), the weights of :func:`fit_towards`.

    Candidates: :func:`fit_towards` from ``theta_tool`` for every (lam, mix, degrees) of the grid
    (``mix`` the measured rows' share, 0 = the model only; ``None`` in ``degree_sets`` stands for
    ``template_degrees``, the template's orders, e.g. :func:`template_degrees` of the arm json,
    and means 4 everywhere when that is None; repeated orders are tried once), plus theta_tool
    unchanged (lam = inf). Each is scored on ``select`` (measured, mask (N,) or (N, 6)) by the
    average over joints of per-joint RRMSE sqrt(sum w err^2 / sum w tau^2) (float64); the lowest
    wins, ties (within ``SCORE_TIE``) going to theta_tool, then to the earlier candidate.

    Per-joint fallback: for each joint j in order whose RRMSE under the winner is above
    theta_tool's, joint j's polynomials (theta_pos[j], theta_neg[j]) are replaced by theta_tool's,
    and the replacement is kept if the average on ``select`` does not rise. theta_g stays the
    winner's: it is shared by every joint, so the tool's joint j is restored only where the shared
    theta_g allows (joint j's torque becomes the winner's gravity term plus the tool's polynomial,
    not the tool's joint j).

    The console's terms (``console``, the tool json's :class:`pkd_jax.deploy.console.Console`):
    every candidate is also scored by the console's output on ``select`` in each of
    :data:`pkd_jax.deploy.console.MODES` (``eq20``: the row's direction; ``rest``: velocity 0, the
    mean of the two polynomials; ``moving``: the saturation velocity in the row's direction), each
    clamped (theta_tool by ``console``'s limits, a candidate by ``export_limits`` (lower, upper),
    default the same); ``select_avg_rrmse`` is then the clamped eq20 score. More candidates: fits
    to the console's two parts of the model (``targets`` "console": the model's mean at rest with
    u = 0.5 rows, and its blend at +- the saturation velocity, eq. 21's mean and half-difference in
    the console's weights), mixed with the measured rows as the eq. 20 ones (mix < 1). A candidate
    worse than theta_tool in any mode (beyond ``SCORE_TIE``) is not admissible; the admissible one
    with the lowest sum of the three mode averages wins (ties to the tool, then the earlier). The
    per-joint fallback then applies to a joint worse than the tool in any mode, kept where the
    result stays admissible and its sum does not rise.

    Fewer than ``min_select_rows`` selection rows (poses with any weight): theta_tool unchanged,
    with ``note`` in the report saying so.

    By construction the returned json's average selection RRMSE is never above theta_tool's: the
    tool is a candidate, wins ties, and a fallback is kept only when the average does not rise.
    The selection score of the choice is optimistic (it was chosen on it); judge it on a test split.

    Returns (theta, report): theta float64 numpy PTMParams; report (JSON-serialisable, RRMSE as
    fractions) with ``candidates`` (every candidate's ``lam`` ("inf" for the tool), ``mix``,
    ``degrees``, ``select_avg_rrmse``, ``select_rrmse`` per joint; the tool first), ``chosen``
    (the winner's index into candidates and its settings), ``fallback_joints`` (joint numbers
    1..6 whose polynomials are the tool's), ``tool`` and ``final`` (selection scores), ``rms_Nm``,
    ``n_poses``, ``seed``, ``n_select_rows``, ``rule``; with ``console`` also per candidate
    ``targets``, ``select_console`` ({mode: {avg, per_joint}}) and ``admissible``.
    Raises ValueError for limits of another arm, a model output of the wrong shape or with NaN /
    inf, rows of the wrong shape, a joint without weighted training or selection torque, grid
    entries out of range (lams >= 0 finite, mixes in [0, 1], degrees 6 integers in 0..4).
    """
    who = "choose_export"
    check_limits(limits, who)
    x_tool = _theta64(theta_tool, who)
    if n_poses < 1:
        raise ValueError(f"{who}: n_poses must be >= 1, got {n_poses}")
    lams = [_check_lam(lam, who) for lam in lams]
    if not lams or not np.all(np.isfinite(lams)):
        raise ValueError(f"{who}: lams must be a non-empty list of finite numbers >= 0 (the tool is always tried)")
    mixes = [float(m) for m in mixes]
    if not mixes or not all(0.0 <= m <= 1.0 for m in mixes):
        raise ValueError(f"{who}: mixes must be a non-empty list of shares in [0, 1], got {mixes}")
    tpl = _orders(template_degrees, who)
    orders = []
    for d in degree_sets:
        o = tuple(int(k) for k in (tpl if d is None else _orders(d, who)))
        if o not in orders:
            orders.append(o)
    if not orders:
        raise ValueError(f"{who}: degree_sets is empty")

    tr = _rows(train.q, train.u, train.tau, train.mask, f"{who}: train")
    wsum = tr[3].sum(axis=0)
    if not np.all(wsum > 0):
        raise ValueError(f"{who}: joint {int(np.argmin(wsum > 0)) + 1} has no training row of weight > 0")
    rms = np.sqrt((tr[3] * tr[2] ** 2).sum(axis=0) / wsum)
    rms = _check_rms(rms, f"{who}: the training rows' torque")
    score = _scorer(select, f"{who}: select")
    n_select = int(np.count_nonzero(_row_weights(select.mask, len(select.q), who).any(axis=1)))
    modes = _console_scorer(select, console, export_limits, f"{who}: select") if console is not None else None

    def entry(x, tool=False, **settings):
        r = score(x)
        e = {**settings, "select_avg_rrmse": float(r.mean()), "select_rrmse": [float(v) for v in r]}
        if modes is not None:
            m = modes(x, tool)
            e["select_console"] = {k: {"avg": float(v.mean()), "per_joint": [float(y) for y in v]}
                                   for k, v in m.items()}
            eq = e["select_console"]["eq20"]
            e["select_avg_rrmse"], e["select_rrmse"] = eq["avg"], eq["per_joint"]
        return e

    xs = [x_tool]
    candidates = [entry(x_tool, tool=True, lam="inf", mix=None, degrees=None, targets=None)]
    if n_select < min_select_rows:
        report = {"candidates": candidates, "chosen": {"index": 0, "lam": "inf", "mix": None, "degrees": None,
                                                       "targets": None},
                  "fallback_joints": [], "tool": _summary(candidates[0]), "final": _summary(candidates[0]),
                  "n_select_rows": n_select,
                  "note": f"{n_select} selection rows, fewer than {min_select_rows}: the tool's json unchanged",
                  "rms_Nm": [float(v) for v in rms], "n_poses": int(n_poses), "seed": int(seed)}
        return _params64(x_tool), report

    normals = {}
    if any(m < 1 for m in mixes):
        q = sample_q(jax.random.PRNGKey(seed), int(n_poses), limits)
        tp, tn = predict_host(model_both, q, who)
        q2 = np.concatenate([np.asarray(q, np.float64)] * 2)
        u2 = np.concatenate([np.ones(tp.shape), np.zeros(tn.shape)])
        normals["model"] = _normal_equations(q2, u2, np.concatenate([tp, tn]), np.ones(q2.shape), rms)
        if console is not None:   # the console's two parts: the mean at rest, the blend at saturation
            q1 = np.asarray(q, np.float64)
            w_pos = weight(console, np.broadcast_to(console.saturation, q1.shape))
            w_neg = weight(console, np.broadcast_to(-console.saturation, q1.shape))
            qc = np.concatenate([q1] * 3)
            uc = np.concatenate([np.full(q1.shape, 0.5), w_pos, w_neg])
            tc = np.concatenate([0.5 * (tp + tn), w_pos * tp + (1 - w_pos) * tn, w_neg * tp + (1 - w_neg) * tn])
            normals["parts"] = _normal_equations(qc, uc, tc, np.ones(qc.shape), rms)
    if any(m > 0 for m in mixes):
        normals["train"] = _normal_equations(*tr, rms)
    kinds = ["eq20"] + (["console"] if "parts" in normals else [])

    for kind in kinds:
        for m in mixes:
            if kind == "console" and m >= 1:
                continue   # the measured rows alone: the same fit as the eq. 20 kind
            src = normals["model" if kind == "eq20" else "parts"] if m < 1 else None
            h = (1 - m) * src[0] if m < 1 else 0.0
            c = (1 - m) * src[1] if m < 1 else 0.0
            if m > 0:
                h, c = h + m * normals["train"][0], c + m * normals["train"][1]
            for o in orders:
                solve = _solver(x_tool, h, c, np.asarray(o))
                for lam in lams:
                    x = solve(lam)
                    xs.append(x)
                    candidates.append(entry(x, lam=lam, mix=m, degrees=list(o), targets=kind))

    def key(cand) -> float:
        if "select_console" in cand:
            return sum(v["avg"] for v in cand["select_console"].values())
        return cand["select_avg_rrmse"]

    def admissible(cand) -> bool:
        if "select_console" not in cand:
            return True
        tool = candidates[0]["select_console"]
        return all(cand["select_console"][k]["avg"] <= tool[k]["avg"] + SCORE_TIE for k in tool)

    for cand in candidates:
        if "select_console" in cand:
            cand["admissible"] = admissible(cand)
    best = 0
    for i, cand in enumerate(candidates):
        if admissible(cand) and key(cand) < key(candidates[best]) - SCORE_TIE:
            best = i

    x = xs[best].copy()
    cur = candidates[best]
    p = DOF * (DEGREE + 1)
    fallbacks = []
    tool_entry = candidates[0]
    per_joint = lambda e: ([np.asarray(v["per_joint"]) for v in e["select_console"].values()]  # noqa: E731
                           if "select_console" in e else [np.asarray(e["select_rrmse"])])
    for j in range(DOF):
        if not any(a[j] > b[j] for a, b in zip(per_joint(cur), per_joint(tool_entry))):
            continue
        y = x.copy()
        for start in (N_GRAVITY, N_GRAVITY + p):
            sl = slice(start + j * (DEGREE + 1), start + (j + 1) * (DEGREE + 1))
            y[sl] = x_tool[sl]
        ey = entry(y)
        if admissible(ey) and key(ey) <= key(cur):
            x, cur = y, ey
            fallbacks.append(j + 1)
    report = {"candidates": candidates,
              "chosen": {"index": best, **{k: candidates[best][k] for k in ("lam", "mix", "degrees", "targets")}},
              "fallback_joints": fallbacks, "tool": _summary(tool_entry), "final": _summary(cur),
              "n_select_rows": n_select,
              "rule": ("lowest sum of the console's eq20, rest and moving avg RRMSE on the selection rows among the "
                       "candidates not worse than the tool's json in any of the three" if console is not None else
                       "lowest eq. 20 avg RRMSE on the selection rows"),
              "rms_Nm": [float(v) for v in rms], "n_poses": int(n_poses), "seed": int(seed)}
    return _params64(x), report


def max_difference(theta_a: PTMParams, theta_b: PTMParams, limits: JointLimits, n_poses: int = 20000,
                   seed: int = 2) -> dict:
    """The largest |tau_a - tau_b| per joint (N*m) of two eq. 20 parameter sets over ``n_poses``
    poses drawn inside ``limits`` (key ``seed``), after positive and negative motion.

    eq. 20, tau(q, u) = g dpsi/dq(q) theta_g + u P(q; theta_pos) + (1 - u) P(q; theta_neg), is
    linear in theta, so the difference is eq. 20 of theta_a - theta_b (float64). A json chosen on
    measured rows is only checked where the arm was recorded; this says how far it parts from
    another (e.g. the tool's) over the console's whole travel, polynomials extrapolating included.
    Returns ``max_abs_Nm`` (per joint, both directions), ``max_abs_pos_Nm``, ``max_abs_neg_Nm``,
    ``at_q_deg`` (per joint, the pose of the largest difference, degrees), ``n_poses``, ``seed``.
    """
    who = "max_difference"
    check_limits(limits, who)
    dx = _theta64(theta_a, who) - _theta64(theta_b, who)
    if n_poses < 1:
        raise ValueError(f"{who}: n_poses must be >= 1, got {n_poses}")
    q = np.asarray(sample_q(jax.random.PRNGKey(seed), int(n_poses), limits), np.float64)
    dp, dn = (np.abs(t) for t in _both64(dx, _regressor_parts(q)))
    both = np.maximum(dp, dn)
    at = np.argmax(both, axis=0)
    return {"max_abs_Nm": [float(v) for v in both.max(axis=0)],
            "max_abs_pos_Nm": [float(v) for v in dp.max(axis=0)],
            "max_abs_neg_Nm": [float(v) for v in dn.max(axis=0)],
            "at_q_deg": [[float(v) for v in np.degrees(q[i])] for i in at],
            "n_poses": int(n_poses), "seed": int(seed)}


def safe_limits(rows: Samples, lower, upper) -> tuple[np.ndarray, np.ndarray]:
    """The dVRK tool's rule for the console's safe torque limits (its ``mlse.m``: the min / max of
    the torques it was identified from) over measured ``rows`` (the rows an export learned from;
    mask (N,) or (N, 6), only weighted entries count), per joint, never narrower than (``lower``,
    ``upper``) (the tool json's limits): (min(lower, min tau), max(upper, max tau)), N*m."""
    who = "safe_limits"
    _, _, tau, w = _rows(rows.q, rows.u, rows.tau, rows.mask, who)
    lo, hi = (np.broadcast_to(np.asarray(x, np.float64), (DOF,)) for x in (lower, upper))
    t_lo = np.where(w > 0, tau, np.inf).min(axis=0)
    t_hi = np.where(w > 0, tau, -np.inf).max(axis=0)
    return np.minimum(lo, t_lo), np.maximum(hi, t_hi)


def departure(theta: PTMParams, theta_ref: PTMParams, q) -> np.ndarray:
    """(6,) per joint the largest |tau - tau_ref| (N*m) of two eq. 20 parameter sets over poses q
    (N, 6), after positive and after negative motion (0 where q is empty)."""
    who = "departure"
    q = np.asarray(q, np.float64).reshape(-1, DOF)
    if not len(q):
        return np.zeros(DOF)
    dp, dn = (np.abs(t) for t in _both64(_theta64(theta, who) - _theta64(theta_ref, who), _regressor_parts(q)))
    return np.maximum(dp, dn).max(axis=0)


def fall_back_outside(theta: PTMParams, theta_tool: PTMParams, q_outside, band) -> tuple[PTMParams, dict]:
    """Joints whose json departs from the tool's by more than half the safe band ``band`` (6,) N*m
    (upper - lower of the tool's json) on poses ``q_outside`` (the console's travel outside the
    recorded box, where no measured row checked the export) get the tool's polynomials
    (theta_pos[j], theta_neg[j]; theta_g, shared by every joint, stays). Returns (theta, report:
    per joint the departure before and after, in N*m and as a fraction of the band, and the joints
    that fell back)."""
    band = np.broadcast_to(np.asarray(band, np.float64), (DOF,))
    before = departure(theta, theta_tool, q_outside)
    x, x_tool = _theta64(theta, "fall_back_outside"), _theta64(theta_tool, "fall_back_outside")
    p = DOF * (DEGREE + 1)
    joints = [j + 1 for j in range(DOF) if before[j] > 0.5 * band[j]]
    for j in joints:
        for start in (N_GRAVITY, N_GRAVITY + p):
            sl = slice(start + (j - 1) * (DEGREE + 1), start + j * (DEGREE + 1))
            x[sl] = x_tool[sl]
    out = _params64(x)
    after = departure(out, theta_tool, q_outside)
    r = lambda a: [round(float(v), 6) for v in a]  # noqa: E731
    frac = lambda a: [round(float(v / b), 6) if b > 0 else None for v, b in zip(a, band)]  # noqa: E731
    return out, {"poses": int(np.asarray(q_outside).reshape(-1, DOF).shape[0]), "band_Nm": r(band),
                 "max_abs_Nm": r(before), "fraction_of_band": frac(before), "fallback_joints": joints,
                 "after_max_abs_Nm": r(after), "after_fraction_of_band": frac(after)}



__all__ = ["EXPORT_DEGREE_SETS", "EXPORT_LAMS", "EXPORT_MIXES", "MIN_SELECT_ROWS", "N_UNKNOWNS", "SCORE_TIE", "UNEXCITED",
           "choose_export", "departure", "fall_back_outside", "fit_towards", "max_difference", "safe_limits"]
