import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.metrics import rms, rrmse
from pkd_jax.model import predict
from pkd_jax.sweep import pad, stack, train_many
from pkd_jax.train import TrainConfig, hyper, make_train, validate_hyper
from pkd_jax.types import Samples

CFG = dict(revolute=(True, True), hidden=(8, 8), max_epochs=200, patience=5)


def toy(key, n):
    """A 2-joint arm-like function with a direction offset."""
    kq, ku = jax.random.split(key)
    q = jax.random.uniform(kq, (n, 2), minval=-1.5, maxval=1.5)
    u = (jax.random.uniform(ku, (n, 2)) > 0.5).astype(jnp.float32)
    tau = jnp.stack([jnp.sin(q[:, 0]) + 0.5 * jnp.cos(q[:, 0] + q[:, 1]),
                     0.5 * jnp.cos(q[:, 0] + q[:, 1])], -1) + 0.2 * (2 * u - 1)
    return Samples(q, u, tau, jnp.ones(n))


@pytest.fixture(scope="module")
def sets():
    return toy(jax.random.PRNGKey(0), 64), toy(jax.random.PRNGKey(1), 256), toy(jax.random.PRNGKey(2), 32)


@pytest.mark.parametrize("method", ["lfs", "pkd"])
def test_vmap_over_seeds_equals_separate_calls(sets, method):
    sys, ptm, valid = sets
    cfg = TrainConfig(method=method, **CFG)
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
        # float32 sums run in another order when batched; over ~100 Adam steps that drifts
        # by ~1e-3 relative, while different seeds differ by O(1)
        np.testing.assert_allclose(batched.valid_curve[i], single.valid_curve, rtol=1e-2, atol=1e-6)
        for a, b in zip(jax.tree.leaves(batched.params), jax.tree.leaves(single.params)):
            np.testing.assert_allclose(a[i], b, rtol=1e-2, atol=2e-3)
    # members stop at different epochs, so freezing after the stop was exercised
    assert len(set(stops)) > 1 or max(stops) < CFG["max_epochs"]


def test_padding_does_not_change_training(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(method="pkd", **CFG)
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
    cfg = TrainConfig(method="lfs", **{**CFG, "max_epochs": 400, "patience": 3})
    r = jax.jit(make_train(cfg))(jax.random.PRNGKey(0), hyper(lr=0.2), sys, None, valid)
    stop, best = int(r.stop_epoch), int(r.best_epoch)
    assert stop < 400 and stop == best + 1 + 3
    vc = np.asarray(r.valid_curve)
    assert np.all(np.isfinite(vc[:stop])) and np.all(np.isnan(vc[stop:]))
    assert np.nanargmin(vc) == best
    # the returned parameters are the best ones: their validation error is the curve's minimum
    from pkd_jax.losses import masked_loss
    from pkd_jax.encoding import encode
    from pkd_jax.nets import dual_apply
    from pkd_jax.normalisation import normalise_in, normalise_out
    x = normalise_in(r.stats, encode(valid.q, cfg.revolute))
    vl = masked_loss("smooth_l1", dual_apply(r.params, x, valid.u), normalise_out(r.stats, valid.tau), valid.mask)
    assert float(vl) == pytest.approx(float(vc[best]), rel=1e-5)


def test_training_learns_the_toy_function(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(method="lfs", revolute=(True, True), hidden=(30, 30), max_epochs=600, patience=50)
    big = toy(jax.random.PRNGKey(5), 512)
    r = jax.jit(make_train(cfg))(jax.random.PRNGKey(0), hyper(lr=0.02, weight_decay=0.0), big, None, valid)
    test = toy(jax.random.PRNGKey(9), 500)
    err = rrmse(predict(r.params, r.stats, test.q, test.u, cfg.revolute), test.tau)
    assert float(err.mean()) < 0.1


def test_pkd_with_a_perfect_teacher_beats_lfs_on_tiny_data():
    sys, valid = toy(jax.random.PRNGKey(0), 12), toy(jax.random.PRNGKey(2), 32)
    ptm = toy(jax.random.PRNGKey(1), 2000)
    test = toy(jax.random.PRNGKey(9), 500)
    base = dict(revolute=(True, True), hidden=(30, 30), max_epochs=400, patience=40)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    errs = {}
    for m in ("lfs", "pkd"):
        r, _ = train_many(TrainConfig(method=m, **base), keys, hyper(lr=0.01, lam0=0.9, lam1=0.9), sys, ptm, valid)
        e = jax.vmap(lambda p, s: rrmse(predict(p, s, test.q, test.u, base["revolute"]), test.tau))(r.params, r.stats)
        errs[m] = float(e.mean())
    assert errs["pkd"] < 0.5 * errs["lfs"]


def test_stack_pads_to_the_largest_set(sets):
    sys, ptm, valid = sets
    st = stack([sys, valid])
    assert st.q.shape == (2, 64, 2) and float(st.mask[1].sum()) == 32


def test_metrics_known_values():
    tau = jnp.array([[1.0, 2.0], [-1.0, 2.0]])
    pred = tau + jnp.array([[0.5, 0.0], [0.5, 2.0]])
    np.testing.assert_allclose(rrmse(pred, tau), [0.5, np.sqrt(0.5)], rtol=1e-6)
    np.testing.assert_allclose(rms(pred, tau), [0.5, np.sqrt(2.0)], rtol=1e-6)
    np.testing.assert_allclose(rrmse(pred, tau, jnp.array([1.0, 0.0])), [0.5, 0.0], atol=1e-7)


@pytest.mark.parametrize("field,value,match", [
    ("patience", 0, "patience"), ("method", "bp", "method"), ("loss", "l1", "loss"),
    ("mix", "sum", "mix"), ("max_epochs", 0, "max_epochs"), ("hidden", (), "hidden")])
def test_impossible_static_configs_are_named(field, value, match):
    with pytest.raises(ValueError, match=match):
        make_train(TrainConfig(**{field: value}))


def test_lambda_outside_unit_interval_rejected_for_convex_pkd_only():
    with pytest.raises(ValueError, match=r"lam0.*\[0, 1\]"):
        validate_hyper(TrainConfig(method="pkd", mix="convex"), hyper(lam0=2.0))
    validate_hyper(TrainConfig(method="pkd", mix="additive"), hyper(lam0=2.0))
    with pytest.raises(ValueError, match="lr"):
        validate_hyper(TrainConfig(), hyper(lr=0.0))


def test_bad_samples_are_rejected_with_the_set_named(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(method="pkd", **CFG)
    bad = sys._replace(tau=sys.tau.at[3, 1].set(jnp.nan))
    with pytest.raises(ValueError, match="sys: tau contains NaN"):
        train_many(cfg, jax.random.split(jax.random.PRNGKey(0), 2), hyper(), bad, ptm, valid)
    with pytest.raises(ValueError, match=r"valid: q must be"):
        train_many(cfg, jax.random.split(jax.random.PRNGKey(0), 2), hyper(), sys, ptm, valid._replace(q=valid.q[:, :1]))
