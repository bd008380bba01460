"""Robust training building blocks: huber / cauchy losses and median-IQR normalisation."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.losses import CAUCHY_SCALE, HUBER_DELTA, LOSSES, elementwise, masked_loss
from pkd_jax.core.normalisation import IQR_TO_SIGMA, fit_stats, fit_stats_robust, masked_quantile


def test_robust_losses_known_values():
    d = jnp.array([[0.0, 0.5, 3.0, -3.0]])
    lin = HUBER_DELTA * (3.0 - HUBER_DELTA / 2)
    np.testing.assert_allclose(elementwise("huber", d, 0 * d), [[0.0, 0.125, lin, lin]], rtol=1e-6)
    # continuous at the kink: both pieces give delta^2 / 2 there
    at = jnp.array([HUBER_DELTA * (1 - 1e-6), HUBER_DELTA * (1 + 1e-6)])
    np.testing.assert_allclose(elementwise("huber", at, 0 * at), [HUBER_DELTA ** 2 / 2] * 2, rtol=1e-5)
    c = CAUCHY_SCALE
    np.testing.assert_allclose(elementwise("cauchy", jnp.array([0.0, c, -c]), jnp.zeros(3)),
                               [0.0, 0.5 * c * c * np.log(2.0), 0.5 * c * c * np.log(2.0)], rtol=1e-6)
    # the quadratic part of both is d^2 / 2 near 0
    np.testing.assert_allclose(elementwise("cauchy", jnp.array([1e-2]), jnp.zeros(1)), [0.5e-4], rtol=1e-4)
    # smooth_l1 and mse keep their numbers
    d2 = jnp.array([[0.5, 2.0]])
    np.testing.assert_allclose(elementwise("smooth_l1", d2, 0 * d2), [[0.125, 1.5]])
    np.testing.assert_allclose(elementwise("mse", d2, 0 * d2), [[0.25, 4.0]])
    assert LOSSES == ("smooth_l1", "mse", "huber", "cauchy")
    with pytest.raises(ValueError, match=r"unknown loss 'tukey'.*'huber', 'cauchy'"):
        elementwise("tukey", d, d)


def test_robust_losses_bound_the_pull_of_a_spike():
    big = jnp.array([1000.0])
    # huber's gradient is capped at delta, cauchy's falls off as c^2 / d
    g_h = jax.grad(lambda p: elementwise("huber", p, jnp.zeros(1)).sum())(big)
    g_c = jax.grad(lambda p: elementwise("cauchy", p, jnp.zeros(1)).sum())(big)
    np.testing.assert_allclose(g_h, [HUBER_DELTA], rtol=1e-6)
    np.testing.assert_allclose(g_c, [1000.0 / (1 + (1000.0 / CAUCHY_SCALE) ** 2)], rtol=1e-5)


@pytest.mark.parametrize("kind", ["huber", "cauchy"])
def test_robust_loss_gradients_match_finite_differences(kind):
    rng = np.random.default_rng(1)
    # straddle the huber kink at +-delta and the cauchy scale, but keep clear of the kink itself
    pred = rng.uniform(-4, 4, (7, 3))
    pred[np.abs(np.abs(pred) - HUBER_DELTA) < 0.05] += 0.2
    tgt = np.zeros((7, 3))
    mask = np.array([1, 1, 0, 1, 1, 0, 1], float)
    with jax.enable_x64(True):
        f = lambda p: masked_loss(kind, p, jnp.asarray(tgt), jnp.asarray(mask))
        g = np.asarray(jax.grad(f)(jnp.asarray(pred)))
        h = 1e-6
        fd = np.zeros_like(pred)
        for idx in np.ndindex(pred.shape):
            e = np.zeros_like(pred)
            e[idx] = h
            fd[idx] = (float(f(jnp.asarray(pred + e))) - float(f(jnp.asarray(pred - e)))) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9)
    assert np.all(g[mask == 0] == 0)          # masked rows get no gradient
    assert np.all(np.abs(g[mask == 1]) > 0)


@pytest.mark.parametrize("kind", ["huber", "cauchy"])
def test_robust_loss_ignores_masked_rows_and_vmaps(kind):
    rng = np.random.default_rng(2)
    pred = jnp.asarray(rng.normal(size=(3, 10, 6)), jnp.float32)
    tgt = jnp.asarray(rng.normal(size=(3, 10, 6)), jnp.float32)
    mask = jnp.asarray((rng.random((3, 10)) > 0.3), jnp.float32)
    loop = jnp.stack([masked_loss(kind, pred[i], tgt[i], mask[i]) for i in range(3)])
    vm = jax.jit(jax.vmap(lambda p, t, m: masked_loss(kind, p, t, m)))(pred, tgt, mask)
    np.testing.assert_allclose(vm, loop, rtol=1e-6)
    # padding rows with garbage change nothing
    garbage = jnp.where(mask[..., None] > 0, pred, 1e6)
    vg = jax.vmap(lambda p, t, m: masked_loss(kind, p, t, m))(garbage, tgt, mask)
    np.testing.assert_allclose(vg, loop, rtol=1e-6)
    # and equal the plain mean over the real rows
    m0 = np.asarray(mask[0]) > 0
    want = np.asarray(elementwise(kind, pred[0][m0], tgt[0][m0])).mean()
    assert float(loop[0]) == pytest.approx(want, rel=1e-6)


def test_robust_stats_known_values():
    x = jnp.asarray([[1.0, 10.0], [2.0, 10.0], [3.0, 10.0], [4.0, 10.0], [5.0, 10.0], [99.0, -5.0]])
    mask = jnp.asarray([1, 1, 1, 1, 1, 0], jnp.float32)
    s = fit_stats_robust(x, x[:, :1] * 2, mask)
    np.testing.assert_allclose(s.mu_in, [3.0, 10.0])
    np.testing.assert_allclose(s.sigma_in, [2.0 / IQR_TO_SIGMA, 1.0], rtol=1e-6)   # constant column -> 1
    np.testing.assert_allclose(s.mu_out, [6.0])
    np.testing.assert_allclose(s.sigma_out, [4.0 / IQR_TO_SIGMA], rtol=1e-6)
    off = fit_stats_robust(x, x, mask, normalise_inputs=False, normalise_outputs=False)
    np.testing.assert_array_equal(off.mu_in, [0, 0])
    np.testing.assert_array_equal(off.sigma_out, [1, 1])
    # no real row: identity
    none = fit_stats_robust(x, x, jnp.zeros(6))
    np.testing.assert_array_equal(none.mu_in, [0, 0])
    np.testing.assert_array_equal(none.sigma_in, [1, 1])


@pytest.mark.parametrize("p", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_masked_quantile_matches_numpy(p):
    rng = np.random.default_rng(3)
    x = rng.normal(size=(37, 4)).astype(np.float32)
    m = (rng.random(37) > 0.4).astype(np.float32)
    np.testing.assert_allclose(masked_quantile(jnp.asarray(x), jnp.asarray(m), p),
                               np.quantile(x[m > 0], p, axis=0), rtol=1e-6, atol=1e-6)


def test_robust_stats_ignore_masked_rows_and_vmap():
    rng = np.random.default_rng(4)
    x = jnp.asarray(rng.normal(size=(4, 50, 12)), jnp.float32)
    y = jnp.asarray(rng.normal(size=(4, 50, 6)), jnp.float32)
    mask = jnp.asarray(rng.random((4, 50)) > 0.5, jnp.float32)
    loop = [fit_stats_robust(x[i], y[i], mask[i]) for i in range(4)]
    vm = jax.jit(jax.vmap(fit_stats_robust))(x, y, mask)
    for i in range(4):
        for a, b in zip(loop[i], vm):
            np.testing.assert_allclose(b[i], a, rtol=1e-6)
    poisoned = fit_stats_robust(jnp.where(mask[0][:, None] > 0, x[0], 1e9),
                                jnp.where(mask[0][:, None] > 0, y[0], -1e9), mask[0])
    for a, b in zip(poisoned, loop[0]):
        np.testing.assert_array_equal(a, b)


def test_robust_stats_shrug_off_a_1000x_spike():
    rng = np.random.default_rng(5)
    y = rng.normal(0.1, 0.02, size=(400, 6)).astype(np.float32)
    x = rng.normal(size=(400, 12)).astype(np.float32)
    spiked = y.copy()
    spiked[[3, 50, 51, 300], 4] *= 1000.0        # 1 % of the rows, one joint
    m = jnp.ones(400)
    clean_r, dirty_r = fit_stats_robust(x, y, m), fit_stats_robust(x, spiked, m)
    clean_m, dirty_m = fit_stats(x, y, m), fit_stats(x, spiked, m)
    # robust: median and scale of joint 5 move by a small fraction of one clean sigma (the 4
    # spiked rows move the median by 2 order statistics)
    assert abs(float(dirty_r.mu_out[4] - clean_r.mu_out[4])) < 0.1 * float(clean_r.sigma_out[4])
    assert float(dirty_r.sigma_out[4] / clean_r.sigma_out[4]) == pytest.approx(1.0, abs=0.05)
    np.testing.assert_array_equal(np.delete(dirty_r.mu_out, 4), np.delete(clean_r.mu_out, 4))
    # the mean / std are dragged far away by the same spike
    assert float(dirty_m.sigma_out[4] / clean_m.sigma_out[4]) > 100
    assert abs(float(dirty_m.mu_out[4] - clean_m.mu_out[4])) > 10 * float(clean_m.sigma_out[4])
    # on clean normal data the robust scale estimates the same sigma
    np.testing.assert_allclose(clean_r.sigma_out, clean_m.sigma_out, rtol=0.15)
