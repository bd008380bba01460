"""Sharding the run axis over devices gives the one-device result (4 CPU devices, forced)."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from conftest import REPO

SCRIPT = textwrap.dedent("""
    import jax, jax.numpy as jnp, numpy as np
    assert len(jax.devices()) == 4, jax.devices()
    from pkd_jax.experiment.runner import train_many, stack
    from pkd_jax.core.train import TrainConfig, hyper
    from pkd_jax.core.types import Samples

    def make(key, n):
        q = jax.random.uniform(key, (n, 2), minval=-2, maxval=2)
        u = (jax.random.uniform(jax.random.fold_in(key, 1), (n, 2)) > 0.5).astype(jnp.float32)
        tau = jnp.sin(q) + 0.3 * jnp.cos(q[:, ::-1]) + 0.1 * (2 * u - 1)
        return Samples(q, u, tau, jnp.ones((n,), jnp.float32))

    cfg = TrainConfig(objective="pkd", revolute=(True, True), hidden=(8, 8), max_epochs=60, patience=5)
    R = 6  # not a multiple of 4: padded to 8, padding dropped
    keys = jax.random.split(jax.random.PRNGKey(0), R)
    sys_ = stack([make(jax.random.PRNGKey(10 + i), 10 * (i + 1)) for i in range(R)])
    ptm = make(jax.random.PRNGKey(99), 200)
    valid = make(jax.random.PRNGKey(98), 30)
    hp = hyper(lr=0.05, lam0=1.0, lam1=0.3, lam_steps=20)
    a, ta = train_many(cfg, keys, hp, sys_, ptm, valid, axes=(0, None, 0, None, None), shard=False)
    b, tb = train_many(cfg, keys, hp, sys_, ptm, valid, axes=(0, None, 0, None, None), shard=True)
    assert ta["devices"] == 1 and tb["devices"] == 4, (ta, tb)
    assert np.asarray(b.stop_epoch).shape == (R,)
    np.testing.assert_array_equal(np.asarray(a.stop_epoch), np.asarray(b.stop_epoch))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    print("SHARD_OK", np.asarray(a.stop_epoch).tolist())
""")


@pytest.mark.slow
def test_sharded_sweep_equals_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "SHARD_OK" in r.stdout
