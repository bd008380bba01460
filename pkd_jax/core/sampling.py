"""Joint limits and uniform sampling of configurations inside them.

Used for the teacher's samples D_PTM (paper Sec. III-C: T^p configurations drawn uniformly in
the arm's workspace) and for the simulated arm's training / test sets.
"""
from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.types import JointLimits


def make_limits(
    lower: Sequence[float],
    upper: Sequence[float],
    coupling: tuple[int, int] | None = None,
    coupling_lower: float = -np.inf,
    coupling_upper: float = np.inf,
    degrees: bool = True,
) -> JointLimits:
    """Validated :class:`JointLimits`; ``degrees`` converts every angle to radians."""
    lo = np.asarray(lower, dtype=np.float64).reshape(-1)
    hi = np.asarray(upper, dtype=np.float64).reshape(-1)
    if lo.shape != hi.shape:
        raise ValueError(f"joint limits: lower has {lo.size} entries, upper has {hi.size}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"joint limits must be finite, got lower={lo}, upper={hi}")
    bad = np.nonzero(lo >= hi)[0]
    if bad.size:
        j = int(bad[0])
        raise ValueError(
            f"joint limits: joint {j + 1} has lower {lo[j]} >= upper {hi[j]} (lower must be < upper)"
        )
    scale = np.pi / 180.0 if degrees else 1.0
    cl, cu = float(coupling_lower) * scale, float(coupling_upper) * scale
    if coupling is not None:
        i, j = (int(c) for c in coupling)
        if not (0 <= i < lo.size and 0 <= j < lo.size and i != j):
            raise ValueError(f"coupling joints {coupling} are not two distinct joints of {lo.size}")
        if cl >= cu:
            raise ValueError(f"coupling limit lower {coupling_lower} >= upper {coupling_upper}")
        coupling = (i, j)
    return JointLimits(lo * scale, hi * scale, coupling, cl, cu)


def within(q: np.ndarray, limits: JointLimits, tol: float = 0.0) -> np.ndarray:
    """Boolean (N,): each row inside the box and the coupling limit, with slack ``tol`` rad."""
    q = np.atleast_2d(np.asarray(q))
    ok = np.all((q >= limits.lower - tol) & (q <= limits.upper + tol), axis=-1)
    if limits.coupling is not None:
        s = q[:, limits.coupling[0]] + q[:, limits.coupling[1]]
        ok &= (s >= limits.coupling_lower - tol) & (s <= limits.coupling_upper + tol)
    return ok


def check_within(q: np.ndarray, limits: JointLimits, what: str, tol: float = 0.0) -> None:
    """Raise ValueError naming ``what``, the first bad row and joint, if q leaves the limits."""
    q = np.atleast_2d(np.asarray(q))
    if q.shape[-1] != limits.lower.size:
        raise ValueError(f"{what}: q has {q.shape[-1]} joints, the limits have {limits.lower.size}")
    ok = within(q, limits, tol)
    if not ok.all():
        r = int(np.nonzero(~ok)[0][0])
        row = q[r]
        js = np.nonzero((row < limits.lower - tol) | (row > limits.upper + tol))[0]
        if js.size:
            j = int(js[0])
            detail = (f"joint {j + 1} = {np.degrees(row[j]):.2f} deg outside "
                      f"[{np.degrees(limits.lower[j]):.2f}, {np.degrees(limits.upper[j]):.2f}]")
        else:
            a, b = limits.coupling
            detail = (f"joint {a + 1} + joint {b + 1} = {np.degrees(row[a] + row[b]):.2f} deg outside "
                      f"[{np.degrees(limits.coupling_lower):.2f}, {np.degrees(limits.coupling_upper):.2f}]")
        raise ValueError(f"{what}: {int((~ok).sum())} of {len(q)} rows outside the joint limits; "
                         f"first is row {r}: {detail}")


def acceptance(limits: JointLimits, n_mc: int = 200_000) -> float:
    """Fraction of the joint box inside the coupling limit (Monte Carlo, fixed seed, host)."""
    if limits.coupling is None:
        return 1.0
    rng = np.random.default_rng(0)
    q = rng.uniform(limits.lower, limits.upper, (n_mc, limits.lower.size))
    return float(within(q, limits).mean())


def sample_q(key: jax.Array, n: int, limits: JointLimits, dtype=jnp.float32) -> jnp.ndarray:
    """(n, dof) configurations uniform inside the box and the coupling limit, by rejection.

    Deterministic in ``key`` and traceable (jit / vmap over keys): it draws a fixed number of
    candidates, sized on the host from the limits' acceptance rate so that running short has
    probability below 1e-9, and keeps the first ``n`` accepted ones.
    """
    if n < 0:
        raise ValueError(f"sample_q: n must be >= 0, got {n}")
    p = acceptance(limits)
    if p < 1e-3:
        raise ValueError(f"sample_q: the coupling limit leaves {p:.1e} of the joint box; check the limits")
    m = int(np.ceil((n + 7 * np.sqrt(n / p) + 32) / p))
    lo = jnp.asarray(limits.lower, dtype)
    hi = jnp.asarray(limits.upper, dtype)
    cand = jax.random.uniform(key, (m, lo.size), dtype, lo, hi)
    ok = jnp.all((cand >= lo) & (cand <= hi), axis=-1)
    if limits.coupling is not None:
        i, j = limits.coupling
        s = cand[:, i] + cand[:, j]
        ok &= (s >= limits.coupling_lower) & (s <= limits.coupling_upper)
    idx = jnp.argsort(~ok, stable=True)[:n]
    return cand[idx]


def sample_u(key: jax.Array, n: int, dof: int, dtype=jnp.float32) -> jnp.ndarray:
    """(n, dof) random directions in {0, 1} (paper eq. 5), independent per joint."""
    return jax.random.bernoulli(key, 0.5, (n, dof)).astype(dtype)


def grid_configurations(limits: JointLimits, per_joint: int = 4) -> np.ndarray:
    """(per_joint^n, n) systematic grid inside the limits, like the real arms' ``uniform/N4``.

    ``per_joint`` evenly spaced values from lower to upper limit per joint; for the coupled
    pair (i, j) the values of joint j are spread over the part of its range that keeps
    q_i + q_j inside the coupling limit for that q_i (as in the recorded grids). Row order:
    the last joint varies fastest.
    """
    lo, hi = np.asarray(limits.lower, np.float64), np.asarray(limits.upper, np.float64)
    n = lo.size
    if per_joint < 1:
        raise ValueError(f"grid_configurations: per_joint must be >= 1, got {per_joint}")
    lin = lambda a, b: np.linspace(a, b, per_joint) if per_joint > 1 else np.array([0.5 * (a + b)])
    axes = [lin(lo[j], hi[j]) for j in range(n)]
    idx = np.stack(np.meshgrid(*[np.arange(per_joint)] * n, indexing="ij"), -1).reshape(-1, n)
    q = np.stack([axes[j][idx[:, j]] for j in range(n)], -1)
    if limits.coupling is not None:
        i, j = limits.coupling
        a = np.maximum(lo[j], limits.coupling_lower - q[:, i])
        b = np.minimum(hi[j], limits.coupling_upper - q[:, i])
        if np.any(a > b):
            raise ValueError("grid_configurations: the coupling limit leaves no room for some grid values")
        t = idx[:, j] / max(per_joint - 1, 1) if per_joint > 1 else np.full(len(q), 0.5)
        q[:, j] = a + t * (b - a)
    return q
