"""The pieces of a pose plan: candidate poses inside the joint limits, the members' and the
teacher's torques at them, space-filling designs and a short visiting path that approaches
every pose from its chosen directions. The criterion that chooses among the candidates with an
ensemble is :mod:`pkd_jax.experiment.acquisition`.

- **Candidates** come from :func:`candidate_pool` (uniform inside the box and the coupling
  limit, :func:`pkd_jax.core.sampling.sample_q`) or from the caller (a recording's rows).
- **Torques**: :func:`member_predictions` (every member of an ensemble, paper eq. 5 picking
  each joint's net by its direction u), :func:`teacher_predictions` and the per-joint weight
  :func:`torque_weight` (1 / RMS of the teacher's torque, so that joints count as in the RRMSE).
- **Space filling** (no model): :func:`space_filling`, greedy k-centre over a pool of recorded
  rows or a scrambled Sobol sequence inside the limits; every prefix of its order is itself
  spread out, so the designs of several budgets are nested.
- **The path**: :func:`visit_order` puts a batch in a short open path from a start pose
  (nearest neighbour, then 2-opt; Euclidean distance in radians); :func:`approach_path` adds
  before every pose a waypoint :data:`APPROACH` rad back along each joint's chosen direction,
  so that the straight move into the pose moves every joint in that direction, and reports the
  directions the path produces (:func:`path_directions`) and its length with the extra travel.
- **Outputs**: :func:`write_pose_csv` and :func:`plot_plan` write the CSV (degrees) and the figure.

Arrays in, arrays out; host numpy in float64.
"""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.stats import qmc

from pkd_jax.core.jaxutil import CompileCache
from pkd_jax.core.sampling import sample_q, within
from pkd_jax.core.types import JointLimits
from pkd_jax.experiment.results import predict_runs
from pkd_jax.experiment.store import atomic_write_csv
from pkd_jax.recordings.dfnn4gcc import CONFIG_NAME, read_limits_config
from pkd_jax.teacher.mlse4pol import psi_mtm, ptm_predict

N_POOL = 4000
"""Default number of candidate poses drawn inside the limits."""
APPROACH = 0.05
"""Radians each joint travels in its chosen direction on the way into a pose (about 3 degrees,
more than the dVRK MTM's backlash; :func:`approach_path`)."""
SAME_TOL = 0.05
"""Rows of a pool within this many radians in every joint are one configuration
(:func:`space_filling`): a recorded grid pose visited twice differs by less than 0.02 rad, two
grid levels by far more."""

_ptm_predict_jit = jax.jit(ptm_predict, static_argnums=3)
_POOL_DRAWS = CompileCache(maxsize=4)


# ------------------------------------------------------------------------------- inputs
def limits_from_config(path: str | Path) -> JointLimits:
    """Joint limits (radians) from a dVRK ``dataCollection_config_customized.json``
    (:func:`pkd_jax.recordings.dfnn4gcc.read_limits_config`, the loader's own reader)."""
    return read_limits_config(path)


def _q2(q, name: str, n: int | None = None) -> np.ndarray:
    a = np.asarray(q, np.float64)
    if a.ndim != 2 or (n is not None and a.shape[1] != n):
        want = f"(N, {n})" if n is not None else "(N, n)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _u2(u, shape: tuple, name: str) -> np.ndarray:
    a = np.asarray(u, np.float64)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if np.any((a != 0) & (a != 1)):
        raise ValueError(f"{name} must hold directions 0 (negative) or 1 (positive)")
    return a


def candidate_pool(limits: JointLimits, n: int = N_POOL, seed: int = 0) -> np.ndarray:
    """(n, dof) candidate poses, uniform inside the box and the coupling limit (float64)."""
    if n < 1:
        raise ValueError(f"candidate_pool: n must be >= 1, got {n}")
    key = (int(n), limits.lower.tobytes(), limits.upper.tobytes(), limits.coupling,
           float(limits.coupling_lower), float(limits.coupling_upper))
    with jax.enable_x64(True):   # one compiled program per (n, limits): sample_q's n and limits are static
        draw = _POOL_DRAWS.get(key, lambda: jax.jit(lambda k: sample_q(k, n, limits, jnp.float64)))
        return np.asarray(draw(jax.random.PRNGKey(seed)))


def normalise(q, limits: JointLimits) -> np.ndarray:
    """q in range-normalised coordinates (q - lower) / (upper - lower): 0..1 over each joint."""
    return (np.asarray(q, np.float64) - limits.lower) / (limits.upper - limits.lower)


# ------------------------------------------------------------------ ensemble and teacher
def member_predictions(params, stats, revolute, q, u, base=None, psi=psi_mtm) -> np.ndarray:
    """(M, N, n) every member's tau(q, u) in N*m, float64: ``params`` / ``stats`` with a
    leading member axis (a vmapped TrainResult's, or a loaded model file's
    ``NumpyModel.params`` / ``.stats``); ``base`` (PTMParams or None), a residual student's PTM
    base, is added to every member (:func:`pkd_jax.experiment.results.predict_runs`)."""
    rev = tuple(bool(r) for r in revolute)
    qj = jnp.asarray(np.asarray(q, np.float32))
    uj = jnp.asarray(np.asarray(u, np.float32))
    offset = None if base is None else _ptm_predict_jit(base, qj, uj, psi)
    return np.asarray(predict_runs(SimpleNamespace(params=params, stats=stats), qj, uj, rev, offset), np.float64)


def teacher_predictions(theta, q, u, psi=psi_mtm) -> np.ndarray:
    """(N, n) the physical teacher's tau(q, u) in N*m, float64 (jitted
    :func:`pkd_jax.teacher.mlse4pol.ptm_predict`): the ``ptm`` of the spread's gap term."""
    qj = jnp.asarray(np.asarray(q, np.float32))
    uj = jnp.asarray(np.asarray(u, np.float32))
    return np.asarray(_ptm_predict_jit(theta, qj, uj, psi), np.float64)


def torque_weight(theta, q, u, psi=psi_mtm) -> np.ndarray:
    """(n,) the per-joint weight of a spread: 1 / RMS over the rows (q, u) of the physical
    teacher ``theta``'s torque (:func:`teacher_predictions`), so that a joint's spread counts
    relative to its torques, as its error counts in the RRMSE (sqrt(mean err^2 / mean tau^2),
    :func:`pkd_jax.core.metrics.rrmse`)."""
    t = teacher_predictions(theta, q, u, psi)
    return 1.0 / np.maximum(np.sqrt((t ** 2).mean(0)), 1e-12)


# ---------------------------------------------------------------- teacher criterion
class Fill(NamedTuple):
    """A space-filling design (:func:`space_filling`), in design order: its first m rows are
    the design of m rows."""

    q: np.ndarray                # (k, n) radians
    u: np.ndarray                # (k, n) direction per joint, 1 positive / 0 negative
    index: np.ndarray | None     # (k,) rows of the candidates (pool-based); None for a Sobol design


def _balanced_pick(rows: np.ndarray, u: np.ndarray, counts: np.ndarray, taken_n: int) -> int:
    """Of the candidate rows ``rows`` (one configuration), the one whose directions keep every
    joint's count of u = 1 nearest half of the ``taken_n + 1`` rows (the first on a tie)."""
    cost = np.abs(counts + u[rows] - 0.5 * (taken_n + 1)).sum(-1)
    return int(rows[int(np.argmin(cost))])


def _configurations(cand: np.ndarray, tol: float) -> np.ndarray:
    """(Nc,) a label per candidate: rows within ``tol`` rad of each other in every joint
    (chained) are one configuration."""
    pairs = cKDTree(cand).query_pairs(tol, p=np.inf, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(cand), len(cand)))
    return connected_components(graph, directed=False)[1]


def _k_centre(cand: np.ndarray, cand_u: np.ndarray, k: int, tol: float) -> np.ndarray:
    z = np.concatenate([np.sin(cand), np.cos(cand)], axis=-1)
    config = _configurations(cand, tol)
    order = np.argsort(config, kind="stable")
    bounds = np.searchsorted(config[order], np.arange(config.max() + 2))
    taken = np.zeros(len(cand), bool)
    counts = np.zeros(cand.shape[1])
    d2 = np.full(len(cand), np.inf)
    idx = np.empty(k, np.int64)
    for i in range(k):
        if i == 0:
            j = int(np.argmin(((z - z.mean(0)) ** 2).sum(-1)))
        else:
            j = int(np.argmax(np.where(taken, -np.inf, d2)))
        same = order[bounds[config[j]]:bounds[config[j] + 1]]
        j = _balanced_pick(same[~taken[same]], cand_u, counts, i)
        idx[i], taken[j] = j, True
        counts += cand_u[j]
        d2 = np.minimum(d2, ((z - z[j]) ** 2).sum(-1))
    return idx


def _sobol(k: int, limits: JointLimits, seed) -> tuple[np.ndarray, np.ndarray]:
    n = limits.lower.size
    words = np.atleast_1d(np.asarray(seed, np.int64)).tolist()
    m = max(int(np.ceil(np.log2(max(k, 2)))), 1)
    while True:
        x = qmc.Sobol(d=n, scramble=True, rng=np.random.default_rng(words)).random_base2(m)
        q = limits.lower + x * (limits.upper - limits.lower)
        q = q[within(q, limits)]
        if len(q) >= k:
            break
        if m >= 30:
            raise ValueError(f"space_filling: the limits keep {len(q)} of 2^{m} Sobol points, fewer than k = {k}")
        m += 1
    mu = max(int(np.ceil(np.log2(max(k, 2)))), 1)
    u = qmc.Sobol(d=n, scramble=True, rng=np.random.default_rng(words + [1])).random_base2(mu)[:k] >= 0.5
    return q[:k], u.astype(np.float64)


def space_filling(k: int, limits: JointLimits | None = None, cand=None, cand_u=None, seed=0,
                  same_tol: float = SAME_TOL) -> Fill:
    """k rows spread over the joint space, nested: the first m rows are the design of m rows.

    Pool-based (``cand`` (Nc, n) radians and their directions ``cand_u`` (Nc, n), e.g. a
    recording's rows): greedy k-centre (maximin) in the encoded space (sin q, cos q) of the
    nets' inputs. The first row is the candidate nearest the pool's centre (the mean encoded
    row), each next one the candidate farthest from every row taken (the first on a tie).
    Candidates within ``same_tol`` rad of each other in every joint are one configuration (a
    grid pose recorded on the way out and on the way back): of its rows not yet taken, the one
    whose directions keep every joint's count of u = 1 nearest half of the rows taken is
    chosen (the first on a tie); its other rows lie next to it and come late.

    Without candidates, inside ``limits``: a scrambled Sobol sequence
    (``scipy.stats.qmc.Sobol(d=n, scramble=True, rng=numpy.random.default_rng(seed))``) mapped
    into the joint box, its points outside the coupling limit dropped
    (:func:`pkd_jax.core.sampling.within`); the directions are a second scrambled Sobol sequence
    of n dimensions (generator ``default_rng([*seed, 1])``) thresholded at 0.5, so that among
    the first m rows each joint has u = 1 floor(m / 2) or ceil(m / 2) times (a Sobol
    coordinate puts each aligned pair of points in the two halves). ``seed`` (an int or a
    sequence of ints) picks the scrambling: one replicate per seed.
    """
    if isinstance(k, bool) or int(k) != k or k < 1:
        raise ValueError(f"space_filling: k must be an integer >= 1, got {k}")
    k = int(k)
    if cand is None:
        if limits is None:
            raise ValueError("space_filling: give the candidates (cand, cand_u) or the joint limits")
        q, u = _sobol(k, limits, seed)
        return Fill(q, u, None)
    c = _q2(cand, "cand", None if limits is None else limits.lower.size)
    if cand_u is None:
        raise ValueError("space_filling: candidates need their directions cand_u")
    cu = _u2(cand_u, c.shape, "cand_u")
    if k > len(c):
        raise ValueError(f"space_filling: k = {k} exceeds the {len(c)} candidates")
    if not same_tol >= 0:
        raise ValueError(f"space_filling: same_tol must be >= 0, got {same_tol}")
    idx = _k_centre(c, cu, k, float(same_tol))
    return Fill(c[idx], cu[idx], idx)


# ------------------------------------------------------------------------ visiting path
def _start(start, limits: JointLimits | None, n: int) -> np.ndarray:
    if start is not None:
        s = np.asarray(start, np.float64).reshape(-1)
        if s.shape != (n,) or not np.all(np.isfinite(s)):
            raise ValueError(f"start must be {n} finite joint angles, got {np.shape(start)}")
        return s
    if limits is None:
        return np.zeros(n)
    return np.clip(np.zeros(n), limits.lower, limits.upper)


def path_length(q, order=None, start=None) -> float:
    """Length (radians, Euclidean in joint space) of the open path start -> q[order[0]] -> ...;
    ``order`` None: the given order; ``start`` None: the path begins at q[order[0]]."""
    q = _q2(q, "q")
    pts = q if order is None else q[np.asarray(order)]
    if start is not None:
        pts = np.vstack([_start(start, None, q.shape[1]), pts])
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def _two_opt(d: np.ndarray, path: list[int]) -> list[int]:
    """2-opt on an open path over the distance matrix ``d`` whose first node is fixed."""
    p = np.asarray(path)
    m = len(p)
    improved = True
    while improved:
        improved = False
        for i in range(1, m - 1):
            j = np.arange(i + 1, m)
            nxt = np.where(j + 1 < m, p[np.minimum(j + 1, m - 1)], -1)
            old = d[p[i - 1], p[i]] + np.where(nxt >= 0, d[p[j], np.maximum(nxt, 0)], 0.0)
            new = d[p[i - 1], p[j]] + np.where(nxt >= 0, d[p[i], np.maximum(nxt, 0)], 0.0)
            delta = new - old
            b = int(np.argmin(delta))
            if delta[b] < -1e-12:
                jj = int(j[b])
                p[i:jj + 1] = p[i:jj + 1][::-1]
                improved = True
    return p.tolist()


def visit_order(q, start=None, limits: JointLimits | None = None) -> np.ndarray:
    """(K,) a short visiting order of the poses q (K, n), an open path from ``start``.

    Nearest neighbour from ``start`` (default: the zero pose clipped into the limits' box,
    the dVRK MTM's home; the origin without limits), then 2-opt; the same 2-opt also runs
    on the given order, and the shorter of the two is returned, so the result is never
    longer than the input order. Distance: Euclidean in radians (the joints move together).
    """
    q = _q2(q, "q")
    kk, n = q.shape
    if kk == 0:
        return np.zeros(0, np.int64)
    s = _start(start, limits, n)
    pts = np.vstack([s, q])
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    left = set(range(1, kk + 1))
    nn = [0]
    while left:
        cur = nn[-1]
        nxt = min(left, key=lambda x: (d[cur, x], x))
        nn.append(nxt)
        left.remove(nxt)
    best = None
    for path in (nn, list(range(kk + 1))):
        p = _two_opt(d, path)
        length = d[p[:-1], p[1:]].sum()
        if best is None or length < best[0] - 1e-12:
            best = (length, p)
    return np.asarray(best[1][1:], np.int64) - 1


class Visit(NamedTuple):
    """A batch on its path (:func:`approach_path`), in visiting order."""

    q: np.ndarray          # (K, n) the poses, radians
    u: np.ndarray          # (K, n) the directions the path produces at each pose
    approach: np.ndarray   # (K, n) the waypoint just before each pose
    order: np.ndarray      # (K,) each pose's row of the given batch
    path_length: float     # radians: start -> approach 1 -> pose 1 -> approach 2 -> ...
    extra_travel: float    # radians of that length the approach waypoints add to the plain path
    start: np.ndarray      # (n,)


def path_directions(waypoints, at, fallback) -> np.ndarray:
    """(K, n) the direction (1 positive, 0 negative) in which each joint last moved before
    reaching the waypoints ``at`` (K,) of the path ``waypoints`` (P, n); a joint that has not
    moved yet keeps ``fallback`` (K, n)."""
    w = _q2(waypoints, "waypoints")
    step = np.diff(w, axis=0)
    last = np.full(w.shape[1], np.nan)
    out = np.asarray(fallback, np.float64).copy()
    at = np.asarray(at, np.int64)
    seen = {int(p): i for i, p in enumerate(at)}
    for p in range(1, len(w)):
        moved = np.abs(step[p - 1]) > 1e-12
        last[moved] = (step[p - 1][moved] > 0).astype(np.float64)
        if p in seen:
            i = seen[p]
            out[i] = np.where(np.isnan(last), out[i], last)
    return out


def approach_path(q, u, limits: JointLimits, start=None, delta: float = APPROACH) -> Visit:
    """The poses q (K, n) in :func:`visit_order` from ``start``, each preceded by the waypoint
    q - delta (2 u - 1): the straight move into the pose moves joint j up where u_j = 1 and down
    where u_j = 0. A waypoint is clipped into the joint box; where it leaves the coupling
    limit, its coupled joints stay at the pose's values (they do not move on the way in). The
    directions reported are those the path produces (:func:`path_directions`): the chosen ones
    wherever a joint moves into the pose."""
    q = _q2(q, "q", limits.lower.size)
    u = _u2(u, q.shape, "u")
    if not delta > 0:
        raise ValueError(f"approach_path: delta must be > 0, got {delta}")
    s = _start(start, limits, q.shape[1])
    order = visit_order(q, s, limits)
    qo, uo = q[order], u[order]
    a = np.clip(qo - delta * (2.0 * uo - 1.0), limits.lower, limits.upper)
    if limits.coupling is not None and len(a):
        out = ~within(a, limits)
        cj = list(limits.coupling)
        a[np.ix_(out, cj)] = qo[np.ix_(out, cj)]
    pts = np.vstack([s, np.stack([a, qo], 1).reshape(-1, q.shape[1])]) if len(q) else s[None]
    produced = path_directions(pts, 2 + 2 * np.arange(len(q)), uo)
    length = path_length(pts)
    return Visit(qo, produced, a, order, length, length - path_length(qo, start=s), s)


# ------------------------------------------------------------------------------ outputs
def write_pose_csv(path_csv: str | Path, q, u, comment: str | None = None, approach=None) -> Path:
    """CSV of the plan in visiting order: header q1_deg..qn_deg, u1..un (and, given
    ``approach`` (K, n), the waypoints a1_deg..an_deg to pass just before each pose); angles in
    DEGREES (4 decimals), u as 0 / 1. ``comment`` becomes a first line ``# ...``. Atomic."""
    q = _q2(q, "q")
    u = _u2(u, q.shape, "u")
    n = q.shape[1]
    a = None if approach is None else _q2(approach, "approach", n)
    if a is not None and a.shape != q.shape:
        raise ValueError(f"write_pose_csv: approach must have shape {q.shape}, got {a.shape}")
    header = [f"q{j + 1}_deg" for j in range(n)] + [f"u{j + 1}" for j in range(n)]
    header += [] if a is None else [f"a{j + 1}_deg" for j in range(n)]
    rows = [header] + [[f"{x:.4f}" for x in np.degrees(qi)] + [str(int(x)) for x in ui]
                       + ([] if a is None else [f"{x:.4f}" for x in np.degrees(a[i])])
                       for i, (qi, ui) in enumerate(zip(q, u))]
    return atomic_write_csv(path_csv, rows, comment)


def plot_plan(png: str | Path, q_recorded, q_planned, limits: JointLimits, title: str = "planned poses") -> Path:
    """PNG of the plan in degrees: one panel per pair of consecutive joints, recorded poses
    grey, planned poses numbered in visiting order with the path drawn, the joint box dashed
    and, on the coupled pair's panel, the coupling limit (a Figure, no pyplot state)."""
    n = limits.lower.size
    qp = _q2(q_planned, "q_planned", n)
    qr = np.zeros((0, n)) if q_recorded is None else _q2(q_recorded, "q_recorded", n)
    lo, hi = np.degrees(limits.lower), np.degrees(limits.upper)
    pairs = [(j, j + 1) for j in range(n - 1)] or [(0, 0)]
    if limits.coupling is not None and tuple(sorted(limits.coupling)) not in pairs:
        pairs.append(tuple(sorted(limits.coupling)))
    cols = min(3, len(pairs))
    rows = int(np.ceil(len(pairs) / cols))
    fig = Figure(figsize=(4.0 * cols, 3.6 * rows))
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    dr, dp = np.degrees(qr), np.degrees(qp)
    for ax, (a, b) in zip(axes, pairs):
        if a == b:                               # one joint: angle against pose number
            ax.plot(np.arange(len(dp)), dp[:, 0], "-o", c="C3", ms=4)
            ax.axhline(lo[0], ls="--", c="k", lw=0.8)
            ax.axhline(hi[0], ls="--", c="k", lw=0.8)
            ax.set_xlabel("pose")
            ax.set_ylabel("q1 (deg)")
            continue
        if len(dr):
            ax.scatter(dr[:, a], dr[:, b], s=4, c="0.6", alpha=0.4, label=f"recorded ({len(dr)})", lw=0)
        ax.plot(dp[:, a], dp[:, b], "-", c="C3", lw=0.8, alpha=0.6)
        ax.scatter(dp[:, a], dp[:, b], s=18, c="C3", zorder=3, label=f"planned ({len(dp)})")
        for i, (x, y) in enumerate(zip(dp[:, a], dp[:, b])):
            ax.annotate(str(i + 1), (x, y), fontsize=6, xytext=(2, 2), textcoords="offset points")
        ax.plot([lo[a], hi[a], hi[a], lo[a], lo[a]], [lo[b], lo[b], hi[b], hi[b], lo[b]], "--", c="k", lw=0.8)
        if limits.coupling is not None and tuple(sorted(limits.coupling)) == (a, b):
            x = np.linspace(lo[a], hi[a], 2)
            for c in (limits.coupling_lower, limits.coupling_upper):
                ax.plot(x, np.degrees(c) - x, ":", c="C0", lw=1.0)
            ax.set_ylim(lo[b] - 0.05 * (hi[b] - lo[b]), hi[b] + 0.05 * (hi[b] - lo[b]))
        ax.set_xlabel(f"q{a + 1} (deg)")
        ax.set_ylabel(f"q{b + 1} (deg)")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[len(pairs):]:
        ax.set_axis_off()
    if len(axes) > len(pairs):                   # a spare panel holds the legend
        axes[len(pairs)].legend(handles, labels, loc="center", fontsize=9)
    else:
        axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    return Path(png)


__all__ = ["APPROACH", "CONFIG_NAME", "Fill", "N_POOL", "SAME_TOL", "Visit", "approach_path", "candidate_pool",
           "limits_from_config", "member_predictions", "normalise", "path_directions", "path_length", "plot_plan",
           "space_filling", "teacher_predictions", "torque_weight", "visit_order", "write_pose_csv"]
