"""A 2-joint arm-like data set with a direction offset, for the training core's tests."""
import jax
import jax.numpy as jnp

from pkd_jax.core.types import Samples

CFG = dict(revolute=(True, True), hidden=(8, 8), max_epochs=200, patience=5)
"""A small TrainConfig for it."""


def toy(key, n):
    """n samples: tau_1 = sin q1 + cos(q1 + q2) / 2, tau_2 = cos(q1 + q2) / 2, +-0.2 by direction."""
    kq, ku = jax.random.split(key)
    q = jax.random.uniform(kq, (n, 2), minval=-1.5, maxval=1.5)
    u = (jax.random.uniform(ku, (n, 2)) > 0.5).astype(jnp.float32)
    tau = jnp.stack([jnp.sin(q[:, 0]) + 0.5 * jnp.cos(q[:, 0] + q[:, 1]),
                     0.5 * jnp.cos(q[:, 0] + q[:, 1])], -1) + 0.2 * (2 * u - 1)
    return Samples(q, u, tau, jnp.ones(n))
