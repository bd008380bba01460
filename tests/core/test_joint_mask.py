"""The per-joint mask (Samples.mask of shape (N, n)): a joint's torque counts only where its
entry is 1 (the dVRK tool's sweeps know one joint's direction per row)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.losses import masked_loss
from pkd_jax.core.metrics import rms, rrmse
from pkd_jax.core.normalisation import fit_stats, fit_stats_robust
from pkd_jax.core.train import TrainConfig, check_samples, hyper, make_train
from pkd_jax.core.types import Samples, row_mask
from pkd_jax.experiment.runner import pad
from pkd_jax.teacher.mlse4pol import identify, ptm_predict
from toy_arm import toy

CFG = dict(revolute=(True, True), hidden=(8, 8), max_epochs=30, patience=5)


def sweeps(s: Samples) -> Samples:
    """Rows alternate: joint 0 known in even rows, joint 1 in odd rows."""
    m = np.zeros(s.q.shape, np.float32)
    m[0::2, 0] = 1
    m[1::2, 1] = 1
    return s._replace(mask=jnp.asarray(m))


def scramble_masked(s: Samples, seed: int) -> Samples:
    """Masked entries (mask 0) get other torques and directions: nothing that counts changes."""
    r = np.random.default_rng(seed)
    m = np.asarray(s.mask) > 0
    tau = np.where(m, np.asarray(s.tau), r.normal(0, 5, s.tau.shape)).astype(np.float32)
    u = np.where(m, np.asarray(s.u), r.integers(0, 2, s.u.shape)).astype(np.float32)
    return s._replace(tau=jnp.asarray(tau), u=jnp.asarray(u))


def test_an_all_ones_joint_mask_equals_the_row_mask():
    s = toy(jax.random.PRNGKey(0), 40)
    full = s._replace(mask=jnp.ones(s.q.shape))
    p = s.tau + 0.1 * jnp.sin(3 * s.q)
    for kind in ("mse", "smooth_l1", "huber"):
        np.testing.assert_allclose(masked_loss(kind, p, s.tau, full.mask), masked_loss(kind, p, s.tau, s.mask), rtol=1e-6)
    np.testing.assert_allclose(rrmse(p, s.tau, full.mask), rrmse(p, s.tau, s.mask), rtol=1e-6)
    np.testing.assert_allclose(rms(p, s.tau, full.mask), rms(p, s.tau, s.mask), rtol=1e-6)
    for fit in (fit_stats, fit_stats_robust):
        for a, b in zip(fit(jnp.sin(s.q), s.tau, full.mask), fit(jnp.sin(s.q), s.tau, s.mask)):
            np.testing.assert_allclose(a, b, rtol=1e-6)
    assert full.n == s.n == 40 and full.per_joint and not s.per_joint


def test_metrics_count_each_joint_only_where_it_is_known():
    s = sweeps(toy(jax.random.PRNGKey(1), 40))
    p = s.tau + 0.1
    want = [np.sqrt(0.01 / np.mean(np.asarray(s.tau, np.float64)[j::2, j] ** 2)) for j in range(2)]   # err 0.1
    np.testing.assert_allclose(rrmse(p, s.tau, s.mask), want, rtol=1e-5)
    # the known value of the loss: mean over the counted entries only
    e = (np.asarray(p) - np.asarray(s.tau)) ** 2
    np.testing.assert_allclose(masked_loss("mse", p, s.tau, s.mask), e[np.asarray(s.mask) > 0].mean(), rtol=1e-6)


def test_stats_of_a_joint_mask_use_each_torque_column_where_it_counts():
    s = sweeps(toy(jax.random.PRNGKey(2), 40))
    st = fit_stats(jnp.sin(s.q), s.tau, s.mask)
    tau = np.asarray(s.tau, np.float64)
    np.testing.assert_allclose(st.mu_out, [tau[0::2, 0].mean(), tau[1::2, 1].mean()], rtol=1e-5)
    np.testing.assert_allclose(st.mu_in, np.sin(np.asarray(s.q, np.float64)).mean(0), rtol=1e-5)   # all rows
    rb = fit_stats_robust(jnp.sin(s.q), s.tau, s.mask)
    np.testing.assert_allclose(rb.mu_out, [np.median(tau[0::2, 0]), np.median(tau[1::2, 1])], rtol=1e-5)


@pytest.mark.parametrize("method", ["pkd", pytest.param("lfs", marks=pytest.mark.slow)])
def test_a_joint_without_a_known_direction_does_not_move_training(method):
    """Scrambling the torques and directions of the masked entries leaves the trained net,
    its statistics and its curves bit for bit unchanged; padding changes nothing either."""
    sys = sweeps(toy(jax.random.PRNGKey(3), 64))
    ptm, valid = toy(jax.random.PRNGKey(4), 128), sweeps(toy(jax.random.PRNGKey(5), 32))
    train = jax.jit(make_train(TrainConfig(objective=method, **CFG)))
    hp = hyper(lr=0.02)
    a = train(jax.random.PRNGKey(0), hp, sys, ptm, valid)
    b = train(jax.random.PRNGKey(0), hp, scramble_masked(sys, 0), ptm, scramble_masked(valid, 1))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = train(jax.random.PRNGKey(0), hp, pad(sys, 80), ptm, pad(valid, 40))
    assert int(c.stop_epoch) == int(a.stop_epoch)
    np.testing.assert_allclose(c.valid_curve, a.valid_curve, rtol=1e-4, atol=1e-6)
    # and the mask matters: the same rows with a row mask train another net
    d = train(jax.random.PRNGKey(0), hp, scramble_masked(sys, 0)._replace(mask=jnp.ones(64)), ptm, valid)
    assert not np.allclose(np.asarray(d.train_curve[:5]), np.asarray(a.train_curve[:5]))


def test_check_samples_takes_either_mask_and_names_a_wrong_one():
    s = sweeps(toy(jax.random.PRNGKey(6), 10))
    check_samples(s, 2, "sys")
    check_samples(s._replace(mask=jnp.ones(10)), 2, "sys")
    with pytest.raises(ValueError, match=r"sys: mask has shape \(10, 3\)"):
        check_samples(s._replace(mask=jnp.ones((10, 3))), 2, "sys")
    with pytest.raises(ValueError, match="no rows with mask 1"):
        check_samples(s._replace(mask=jnp.zeros((10, 2))), 2, "sys")
    np.testing.assert_array_equal(row_mask(np.asarray(s.mask), 2), np.ones(10))


def test_identify_with_a_joint_mask_ignores_the_unknown_entries():
    """The teacher's least squares drops the regressor rows whose entry is 0: scrambled masked
    torques give the same parameters, and the fit of the true model's samples recovers it."""
    from pkd_jax.teacher.mlse4pol import PTMParams
    r = np.random.default_rng(0)
    truth = PTMParams(r.normal(0, 0.05, 10), r.normal(0, 0.02, (6, 5)) * [1, 1, .3, .1, .03],
                      r.normal(0, 0.02, (6, 5)) * [1, 1, .3, .1, .03])
    n = 600
    q = r.uniform(-1, 1, (n, 6))
    u = r.integers(0, 2, (n, 6)).astype(float)
    tau = np.asarray(ptm_predict(PTMParams(*(jnp.asarray(t) for t in truth)), jnp.asarray(q), jnp.asarray(u)), np.float64)
    m = np.zeros((n, 6))
    m[np.arange(n), np.arange(n) % 6] = 1          # one known joint per row
    bad = np.where(m > 0, tau, r.normal(0, 3, tau.shape))
    a = identify(q, u, tau, m, ridge=1e-12)
    b = identify(q, u, bad, m, ridge=1e-12)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-9)
    pred = np.asarray(ptm_predict(a, jnp.asarray(q), jnp.asarray(u)))
    assert np.max(np.abs(pred - tau)[m > 0]) < 1e-4


def test_row_errors_of_a_joint_mask_give_the_metric_of_the_counted_entries():
    """The bootstrap's row figure with a per-joint mask equals rrmse with that mask."""
    from pkd_jax.experiment.intervals import bootstrap_row, row_errors, row_value
    s = sweeps(toy(jax.random.PRNGKey(8), 40))
    p = np.asarray(s.tau) + np.random.default_rng(0).normal(0, 0.1, s.tau.shape)
    r = row_errors(p, np.asarray(s.tau), np.asarray(s.mask))
    assert row_value(r) == pytest.approx(100 * float(np.mean(rrmse(jnp.asarray(p), s.tau, s.mask))), rel=1e-5)
    lo, hi = bootstrap_row(r, draws=200)["ci95"]
    assert lo < row_value(r) < hi
