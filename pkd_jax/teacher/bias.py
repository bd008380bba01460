"""Teachers of a stated bias: the least-squares PTM perturbed until its average RRMSE on a
reference set reaches a target (the "best" and "weak" teachers of the simulated study, Fig. 4,
and the drift test's teacher)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.metrics import rrmse
from pkd_jax.core.types import Samples
from pkd_jax.teacher.mlse4pol import PTMParams, psi_mtm, ptm_predict


def avg_rrmse(theta: PTMParams, s: Samples, psi=psi_mtm) -> float:
    """Average over joints of the teacher's RRMSE on a set (a fraction, not percent);
    ``psi``: the teacher's potential basis (default the MTM's)."""
    return float(np.mean(np.asarray(rrmse(ptm_predict(theta, s.q, s.u, psi), s.tau, s.mask))))


def perturb(theta: PTMParams, scale: float, key: jax.Array) -> PTMParams:
    """theta * (1 + scale * z), z ~ N(0, 1) per parameter, fixed by ``key``."""
    leaves, tree = jax.tree.flatten(theta)
    ks = jax.random.split(key, len(leaves))
    z = [jax.random.normal(k, jnp.shape(x)) for k, x in zip(ks, leaves)]
    return jax.tree.unflatten(tree, [x * (1.0 + scale * zi) for x, zi in zip(leaves, z)])


def teacher_of_bias(theta: PTMParams, target: float, ref: Samples, key: jax.Array,
                    max_scale: float = 20.0, iters: int = 40, psi=psi_mtm) -> tuple[PTMParams, float, float]:
    """Perturb ``theta`` (:func:`perturb`) with the scale found by bisection so that its avg
    RRMSE on ``ref`` equals ``target`` (fraction). Returns (theta', scale, achieved RRMSE).

    If ``theta`` itself is already worse than the target, it is returned unperturbed (scale 0).
    """
    if not 0 < target:
        raise ValueError(f"teacher_of_bias: target RRMSE must be > 0, got {target}")
    base = avg_rrmse(theta, ref, psi)
    if base >= target:
        return theta, 0.0, base
    lo, hi = 0.0, max_scale
    if avg_rrmse(perturb(theta, hi, key), ref, psi) < target:
        raise ValueError(f"teacher_of_bias: a perturbation of scale {max_scale} does not reach "
                         f"RRMSE {target:.3f}")
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if avg_rrmse(perturb(theta, mid, key), ref, psi) < target:
            lo = mid
        else:
            hi = mid
    th = perturb(theta, hi, key)
    return th, hi, avg_rrmse(th, ref, psi)


__all__ = ["avg_rrmse", "perturb", "teacher_of_bias"]
