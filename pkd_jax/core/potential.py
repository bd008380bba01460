"""Physics-structured nets: the holding torque as the gradient of a learned potential.

At rest (dq = ddq = 0) the Euler-Lagrange equation with L = T - V(q) reduces to
tau = dV/dq: the static torque of a conservative arm is a gradient field in joint space
(Lutter, Ritter, Peters, "Deep Lagrangian Networks", ICLR 2019, which learns V as a net of
sin / cos features of q and takes its derivative with autodiff). The nets here are

    potential:        tau(q, u) = dV/dq(q)            + (2u - 1) d(q)
    potential+free:   tau(q, u) = dV/dq(q) + f(q)     + (2u - 1) d(q)

i.e. tau+ = tau_c + d, tau- = tau_c - d with tau_c = dV/dq (+ f). V is a scalar MLP of the
encoded, normalised q (eq. 9-12), differentiated with ``jax.grad`` w.r.t. q through the
encoding and the input normalisation, so tau_c is exactly a gradient field (its Jacobian, the
Hessian of V, is symmetric: curl-free). d (the direction part, half of tau+ - tau-) and the
free part f (any non-conservative disturbance) are unconstrained MLPs of the same inputs.

Units: V = s * MLP_V(x) with one scalar s = mean(sigma_out) (a scalar keeps dV/dq a gradient;
a per-joint scale would not), d = sigma_out * MLP_d(x), f = sigma_out * MLP_f(x); in the
normalised output space of eq. 13 the prediction is (tau - mu_out) / sigma_out, so losses,
early stopping and the inverse normalisation (eq. 14) work unchanged.
"""
from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

from pkd_jax.core.encoding import encode, encoded_dim
from pkd_jax.core.nets import mlp_apply, mlp_init
from pkd_jax.core.normalisation import Stats, normalise_in
from pkd_jax.core.types import PotentialNet

POTENTIAL_ACT = jax.nn.softplus
"""Hidden activation of V: smooth, since tau_c is V's derivative (with ReLU dV/dq would be
piecewise constant in q and its Jacobian 0 almost everywhere)."""


def potential_init(key: jax.Array, revolute: Sequence[bool], hidden: Sequence[int], dtype=jnp.float32, *,
                   free: bool = False) -> PotentialNet:
    """PyTorch-default uniform init (:func:`pkd_jax.core.nets.mlp_init`) of V (E -> hidden -> 1), d
    (E -> hidden -> n) and, with ``free``, f (E -> hidden -> n); E the encoded width."""
    e, n = encoded_dim(revolute), len(revolute)
    kv, kd, kf = jax.random.split(key, 3)
    return PotentialNet(mlp_init(kv, (e, *hidden, 1), dtype), mlp_init(kd, (e, *hidden, n), dtype),
                        mlp_init(kf, (e, *hidden, n), dtype) if free else [])


def energy_scale(stats: Stats) -> jnp.ndarray:
    """The scalar s of V = s * MLP_V: the mean output scale (1 without output normalisation)."""
    return jnp.mean(stats.sigma_out)


def potential_energy(params: PotentialNet, stats: Stats, q: jnp.ndarray, revolute: Sequence[bool]) -> jnp.ndarray:
    """V(q) (...,) in N*m*rad: s * MLP_V(normalise_in(encode(q)))."""
    x = normalise_in(stats, encode(q, revolute))
    return energy_scale(stats) * mlp_apply(params.potential, x, POTENTIAL_ACT)[..., 0]


def conservative_part(params: PotentialNet, stats: Stats, q: jnp.ndarray, revolute: Sequence[bool]) -> jnp.ndarray:
    """tau_c(q) = dV/dq (..., n) in N*m: ``jax.grad`` of sum_i V(q_i) (row i depends on q_i only)."""
    return jax.grad(lambda z: jnp.sum(potential_energy(params, stats, z, revolute)))(q)


def direction_part(params: PotentialNet, stats: Stats, q: jnp.ndarray, revolute: Sequence[bool]) -> jnp.ndarray:
    """d(q) (..., n) in N*m: tau+ - tau- = 2 d."""
    return stats.sigma_out * mlp_apply(params.direction, normalise_in(stats, encode(q, revolute)))


def potential_both(params: PotentialNet, stats: Stats, q: jnp.ndarray,
                   revolute: Sequence[bool]) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(tau+, tau-) in normalised output space (eq. 13): ((dV/dq - mu_out) / sigma_out + f_n + d_n,
    ... - d_n), with f_n, d_n the raw outputs of the free and direction MLPs."""
    x = normalise_in(stats, encode(q, revolute))
    base = (conservative_part(params, stats, q, revolute) - stats.mu_out) / stats.sigma_out
    if len(params.free):
        base = base + mlp_apply(params.free, x)
    d = mlp_apply(params.direction, x)
    return base + d, base - d
