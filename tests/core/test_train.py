import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.metrics import rms, rrmse
from pkd_jax.core.model import predict
from pkd_jax.core.train import TrainConfig, hyper, init_params, make_train, validate_hyper
from pkd_jax.experiment.runner import pad, train_many
from toy_arm import CFG, toy


@pytest.fixture(scope="module")
def sets():
    return toy(jax.random.PRNGKey(0), 64), toy(jax.random.PRNGKey(1), 256), toy(jax.random.PRNGKey(2), 32)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lfs", "pkd"])
def test_vmap_over_seeds_equals_separate_calls(sets, method):
    sys, ptm, valid = sets
    # 40 epochs: the float32 sums of batched and single products (another order) start 1e-7
    # apart and this training amplifies that (2e-5 by epoch 50, 1e-3 to 3e-2 by epoch 100,
    # then O(1): chaotic, with either product layout), which would move stop epochs by chance
    cfg = TrainConfig(objective=method, **{**CFG, "max_epochs": 40})
    hp = hyper(lr=0.1, lam0=0.8, lam1=0.3, lam_steps=20)
    train = jax.jit(make_train(cfg))
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    batched = jax.jit(jax.vmap(make_train(cfg), in_axes=(0, None, None, None, None)))(keys, hp, sys, ptm, valid)
    stops = []
    for i in range(4):
        single = train(keys[i], hp, sys, ptm, valid)
        stops.append(int(single.stop_epoch))
        assert int(batched.stop_epoch[i]) == int(single.stop_epoch)
        assert int(batched.best_epoch[i]) == int(single.best_epoch)
        # different seeds differ by O(1)
        np.testing.assert_allclose(batched.valid_curve[i], single.valid_curve, rtol=1e-3, atol=1e-7)
        for a, b in zip(jax.tree.leaves(batched.params), jax.tree.leaves(single.params)):
            np.testing.assert_allclose(a[i], b, rtol=1e-3, atol=1e-4)
    # members stop at different epochs, so freezing after the stop was exercised
    assert len(set(stops)) > 1 and min(stops) < cfg.max_epochs


@pytest.mark.slow
def test_zero_output_layer_starts_at_the_target_mean(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(objective="pkd", **{**CFG, "max_epochs": 3, "patience": 1})
    key = jax.random.PRNGKey(3)
    uni, zero = init_params(key, cfg), init_params(key, cfg._replace(zero_output_layer=True))
    for net_u, net_z in zip(uni, zero):
        for (wu, bu), (wz, bz) in zip(net_u[:-1], net_z[:-1]):   # same hidden layers
            np.testing.assert_array_equal(wu, wz)
            np.testing.assert_array_equal(bu, bz)
        assert np.all(np.asarray(net_z[-1][0]) == 0) and np.all(np.asarray(net_z[-1][1]) == 0)
        assert np.any(np.asarray(net_u[-1][0]) != 0)
    # a net that cannot move (lr 1e-12) predicts the mean of all training targets, teacher included
    res = jax.jit(make_train(cfg._replace(zero_output_layer=True)))(key, hyper(lr=1e-12), sys, ptm, valid)
    mean = np.concatenate([sys.tau, ptm.tau]).mean(0)
    got = np.asarray(predict(res.params, res.stats, valid.q, valid.u, cfg.revolute))
    np.testing.assert_allclose(got, np.broadcast_to(mean, got.shape), atol=1e-5)
    res_u = jax.jit(make_train(cfg))(key, hyper(lr=1e-12), sys, ptm, valid)
    assert np.abs(np.asarray(predict(res_u.params, res_u.stats, valid.q, valid.u, cfg.revolute)) - mean).max() > 1e-2


@pytest.mark.slow
def test_stop_after_ramp_waits_for_the_lambda_ramp(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(objective="pkd", **{**CFG, "patience": 1})
    hp = hyper(lr=0.3, lam0=1.0, lam1=0.0, lam_steps=40.3)
    key = jax.random.PRNGKey(5)
    plain = jax.jit(make_train(cfg))(key, hp, sys, ptm, valid)
    waited = jax.jit(make_train(cfg._replace(stop_after_ramp=True)))(key, hp, sys, ptm, valid)
    assert int(plain.stop_epoch) < 41 <= int(waited.stop_epoch)
    # the same trajectory up to the first stop; after the ramp, patience 1 applies again
    n = int(plain.stop_epoch)
    np.testing.assert_allclose(waited.valid_curve[:n], plain.valid_curve[:n], rtol=1e-5)
    vc = np.asarray(waited.valid_curve)[:int(waited.stop_epoch)]
    assert int(waited.stop_epoch) == 41 or vc[-1] >= vc[:-1].min()
    # LfS has no ramp: the flag changes nothing
    lfs = TrainConfig(objective="lfs", **{**CFG, "patience": 1})
    a = jax.jit(make_train(lfs))(key, hp, sys, ptm, valid)
    b = jax.jit(make_train(lfs._replace(stop_after_ramp=True)))(key, hp, sys, ptm, valid)
    assert int(a.stop_epoch) == int(b.stop_epoch)


@pytest.mark.slow
def test_padding_does_not_change_training(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(objective="pkd", **CFG)
    hp = hyper(lr=0.02)
    train = jax.jit(make_train(cfg))
    a = train(jax.random.PRNGKey(0), hp, sys, ptm, valid)
    b = train(jax.random.PRNGKey(0), hp, pad(sys, 100), pad(ptm, 300), pad(valid, 40))
    assert int(a.stop_epoch) == int(b.stop_epoch)
    np.testing.assert_allclose(a.valid_curve, b.valid_curve, rtol=1e-4, atol=1e-6)
    for x, y in zip(jax.tree.leaves(a.stats), jax.tree.leaves(b.stats)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)


def test_early_stopping_keeps_best_params_and_masks_curves(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(objective="lfs", **{**CFG, "max_epochs": 400, "patience": 3})
    r = jax.jit(make_train(cfg))(jax.random.PRNGKey(0), hyper(lr=0.2), sys, None, valid)
    stop, best = int(r.stop_epoch), int(r.best_epoch)
    assert stop < 400 and stop == best + 1 + 3
    vc = np.asarray(r.valid_curve)
    assert np.all(np.isfinite(vc[:stop])) and np.all(np.isnan(vc[stop:]))
    assert np.nanargmin(vc) == best
    # the returned parameters are the best ones: their validation error is the curve's minimum
    from pkd_jax.core.encoding import encode
    from pkd_jax.core.losses import masked_loss
    from pkd_jax.core.nets import dual_apply
    from pkd_jax.core.normalisation import normalise_in, normalise_out
    x = normalise_in(r.stats, encode(valid.q, cfg.revolute))
    vl = masked_loss("smooth_l1", dual_apply(r.params, x, valid.u), normalise_out(r.stats, valid.tau), valid.mask)
    assert float(vl) == pytest.approx(float(vc[best]), rel=1e-5)


@pytest.mark.slow
def test_training_learns_the_toy_function(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(objective="lfs", revolute=(True, True), hidden=(30, 30), max_epochs=600, patience=50)
    big = toy(jax.random.PRNGKey(5), 512)
    r = jax.jit(make_train(cfg))(jax.random.PRNGKey(0), hyper(lr=0.02, weight_decay=0.0), big, None, valid)
    test = toy(jax.random.PRNGKey(9), 500)
    err = rrmse(predict(r.params, r.stats, test.q, test.u, cfg.revolute), test.tau)
    assert float(err.mean()) < 0.1


@pytest.mark.slow
def test_pkd_with_a_perfect_teacher_beats_lfs_on_tiny_data():
    sys, valid = toy(jax.random.PRNGKey(0), 12), toy(jax.random.PRNGKey(2), 32)
    ptm = toy(jax.random.PRNGKey(1), 2000)
    test = toy(jax.random.PRNGKey(9), 500)
    base = dict(revolute=(True, True), hidden=(30, 30), max_epochs=400, patience=40)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    errs = {}
    for m in ("lfs", "pkd"):
        r, _ = train_many(TrainConfig(objective=m, **base), keys, hyper(lr=0.01, lam0=0.9, lam1=0.9), sys, ptm, valid)
        e = jax.vmap(lambda p, s: rrmse(predict(p, s, test.q, test.u, base["revolute"]), test.tau))(r.params, r.stats)
        errs[m] = float(e.mean())
    assert errs["pkd"] < 0.5 * errs["lfs"]


def test_metrics_known_values():
    tau = jnp.array([[1.0, 2.0], [-1.0, 2.0]])
    pred = tau + jnp.array([[0.5, 0.0], [0.5, 2.0]])
    np.testing.assert_allclose(rrmse(pred, tau), [0.5, np.sqrt(0.5)], rtol=1e-6)
    np.testing.assert_allclose(rms(pred, tau), [0.5, np.sqrt(2.0)], rtol=1e-6)
    np.testing.assert_allclose(rrmse(pred, tau, jnp.array([1.0, 0.0])), [0.5, 0.0], atol=1e-7)


@pytest.mark.parametrize("field,value,match", [
    ("patience", 0, "patience"), ("objective", "bp", "objective"), ("loss", "l1", "loss"),
    ("mix", "sum", "mix"), ("max_epochs", 0, "max_epochs"), ("hidden", (), "hidden")])
def test_impossible_static_configs_are_named(field, value, match):
    with pytest.raises(ValueError, match=match):
        make_train(TrainConfig(**{field: value}))


def test_lambda_outside_unit_interval_rejected_for_convex_pkd_only():
    with pytest.raises(ValueError, match=r"lam0.*\[0, 1\]"):
        validate_hyper(TrainConfig(objective="pkd", mix="convex"), hyper(lam0=2.0))
    validate_hyper(TrainConfig(objective="pkd", mix="additive"), hyper(lam0=2.0))
    with pytest.raises(ValueError, match="lr"):
        validate_hyper(TrainConfig(), hyper(lr=0.0))


def test_bad_samples_are_rejected_with_the_set_named(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(objective="pkd", **CFG)
    bad = sys._replace(tau=sys.tau.at[3, 1].set(jnp.nan))
    with pytest.raises(ValueError, match="sys: tau contains NaN"):
        train_many(cfg, jax.random.split(jax.random.PRNGKey(0), 2), hyper(), bad, ptm, valid)
    with pytest.raises(ValueError, match=r"valid: q must be"):
        train_many(cfg, jax.random.split(jax.random.PRNGKey(0), 2), hyper(), sys, ptm, valid._replace(q=valid.q[:, :1]))


@pytest.mark.slow
def test_teacher_batch_windows_partition_the_teacher_samples(sets):
    """teacher_batch = T^p / 4 with lambda = 1 and a net that cannot move: each epoch's loss is
    L_ptm on a quarter of D_PTM, four consecutive epochs cover it once (their mean is the full-
    batch loss), and the next four repeat the same windows; N >= T^p is the full batch."""
    sys, ptm, valid = sets
    n_p = int(ptm.q.shape[0])
    cfg = TrainConfig(objective="pkd", **{**CFG, "max_epochs": 8, "patience": 100})
    hp = hyper(lr=1e-12, lam0=1.0, lam1=1.0, lam_steps=0.0)
    key = jax.random.PRNGKey(4)
    full = jax.jit(make_train(cfg))(key, hp, sys, ptm, valid)
    mini = jax.jit(make_train(cfg._replace(teacher_batch=n_p // 4)))(key, hp, sys, ptm, valid)
    tf, tm = np.asarray(full.train_curve), np.asarray(mini.train_curve)
    assert np.ptp(tm[:4]) > 1e-4 * tm[:4].mean()                 # the windows differ ...
    np.testing.assert_allclose(tm[:4].mean(), tf[0], rtol=1e-5)  # ... and partition D_PTM
    np.testing.assert_allclose(tm[4:8], tm[:4], rtol=1e-6)
    same = jax.jit(make_train(cfg._replace(teacher_batch=n_p)))(key, hp, sys, ptm, valid)
    np.testing.assert_array_equal(np.asarray(same.train_curve), tf)
    with pytest.raises(ValueError, match="teacher_batch"):
        make_train(cfg._replace(teacher_batch=-1))
