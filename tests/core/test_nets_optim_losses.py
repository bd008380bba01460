import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from pkd_jax.core.losses import elementwise, lam_schedule, masked_loss, pkd_mix
from pkd_jax.core.nets import dual_apply, dual_init, l2_norm, mlp_apply, mlp_init, select
from pkd_jax.core.optim import adam_init, adam_update


def test_mlp_shapes_and_torch_default_init_bounds():
    p = mlp_init(jax.random.PRNGKey(0), (12, 30, 30, 30, 6))
    assert [w.shape for w, _ in p] == [(12, 30), (30, 30), (30, 30), (30, 6)]
    assert float(jnp.abs(p[0][0]).max()) <= 1 / np.sqrt(12)
    assert mlp_apply(p, jnp.zeros((7, 12))).shape == (7, 6)
    with pytest.raises(ValueError, match="layer sizes"):
        mlp_init(jax.random.PRNGKey(0), (12, 0, 6))


def test_dual_net_picks_per_joint_by_u():
    p = dual_init(jax.random.PRNGKey(1), (4, 8, 3))
    x = jax.random.normal(jax.random.PRNGKey(2), (5, 4))
    pos, neg = mlp_apply(p.pos, x), mlp_apply(p.neg, x)
    u = jnp.array([[1.0, 0.0, 1.0]] * 5)
    out = dual_apply(p, x, u)
    np.testing.assert_allclose(out[:, 0], pos[:, 0])
    np.testing.assert_allclose(out[:, 1], neg[:, 1])
    np.testing.assert_allclose(select(jnp.ones(3), jnp.ones(3), jnp.zeros(3)), jnp.ones(3))
    assert float(l2_norm(p)) == pytest.approx(sum(float((w ** 2).sum()) for net in p for w, _ in net))


def _adam_numpy(grads_seq, p0, lr, wd, b1=0.9, b2=0.999, eps=1e-8):
    p, m, v = p0.copy(), 0 * p0, 0 * p0
    for t, g in enumerate(grads_seq, start=1):
        g = g + wd * p
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        p = p - lr * (m / (1 - b1 ** t)) / (np.sqrt(v / (1 - b2 ** t)) + eps)
    return p


def test_adam_matches_the_textbook_update_with_coupled_weight_decay():
    rng = np.random.default_rng(0)
    p0 = rng.normal(size=(3, 4)).astype(np.float32)
    gs = [rng.normal(size=(3, 4)).astype(np.float32) for _ in range(5)]
    p, s = jnp.asarray(p0), adam_init(jnp.asarray(p0))
    for g in gs:
        p, s = adam_update(jnp.asarray(g), s, p, 0.05, 1e-2)
    np.testing.assert_allclose(p, _adam_numpy(gs, p0, 0.05, 1e-2), rtol=1e-5, atol=1e-6)
    assert int(s.step) == 5


def test_decoupled_weight_decay_is_adamw():
    p0 = jnp.array([1.0, -2.0])
    g = jnp.array([0.5, 0.5])
    p_c, _ = adam_update(g, adam_init(p0), p0, 0.1, 0.0)
    p_d, _ = adam_update(g, adam_init(p0), p0, 0.1, 0.5, decoupled=True)
    np.testing.assert_allclose(p_d, p_c - 0.1 * 0.5 * p0, rtol=1e-6)


def test_smooth_l1_known_values_and_masking():
    d = jnp.array([[0.5, 2.0]])
    np.testing.assert_allclose(elementwise("smooth_l1", d, 0 * d), [[0.125, 1.5]])
    np.testing.assert_allclose(elementwise("mse", d, 0 * d), [[0.25, 4.0]])
    pred = jnp.array([[1.0, 1.0], [100.0, 100.0]])
    tgt = jnp.zeros((2, 2))
    assert float(masked_loss("mse", pred, tgt, jnp.array([1.0, 0.0]))) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="unknown loss"):
        elementwise("l1", d, d)


def test_lambda_schedule_linear_then_constant():
    assert float(lam_schedule(0, 1.0, 0.2, 10)) == pytest.approx(1.0)
    assert float(lam_schedule(5, 1.0, 0.2, 10)) == pytest.approx(0.6)
    assert float(lam_schedule(50, 1.0, 0.2, 10)) == pytest.approx(0.2)
    assert float(lam_schedule(0, 1.0, 0.2, 0)) == pytest.approx(0.2)
    assert float(pkd_mix(2.0, 4.0, 0.25)) == pytest.approx(2.5)
    assert float(pkd_mix(2.0, 4.0, 0.25, "additive")) == pytest.approx(3.0)


def test_loss_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        k = jax.random.PRNGKey(3)
        p = dual_init(k, (4, 5, 2), jnp.float64)
        x = jax.random.normal(k, (9, 4), jnp.float64)
        y = jax.random.normal(jax.random.PRNGKey(4), (9, 2), jnp.float64)
        u = (jax.random.uniform(k, (9, 2)) > 0.5).astype(jnp.float64)
        f = lambda pp: masked_loss("smooth_l1", dual_apply(pp, x, u), y, jnp.ones(9)) + 1e-3 * l2_norm(pp)
        g = jax.grad(f)(p)
        flat, unravel = ravel_pytree(p)
        gflat = ravel_pytree(g)[0]
        h = 1e-6
        for i in range(0, flat.size, 7):
            e = jnp.zeros_like(flat).at[i].set(h)
            fd = (f(unravel(flat + e)) - f(unravel(flat - e))) / (2 * h)
            assert float(gflat[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-8)
