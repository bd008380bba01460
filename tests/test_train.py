import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.metrics import rms, rrmse
from pkd_jax.core.model import predict
from pkd_jax.experiment.learners import train_grid, with_teacher_sizes
from pkd_jax.experiment.runner import pad, stack, take, train_many
from pkd_jax.core.train import Hyper, TrainConfig, hyper, init_params, make_train, validate_hyper
from pkd_jax.core.types import Samples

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
    # 40 epochs: the float32 sums of batched and single products (another order) start 1e-7
    # apart and this training amplifies that (2e-5 by epoch 50, 1e-3 to 3e-2 by epoch 100,
    # then O(1): chaotic, with either product layout), which would move stop epochs by chance
    cfg = TrainConfig(method=method, **{**CFG, "max_epochs": 40})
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


def test_zero_output_layer_starts_at_the_target_mean(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(method="pkd", **{**CFG, "max_epochs": 3, "patience": 1})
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


def test_stop_after_ramp_waits_for_the_lambda_ramp(sets):
    sys, ptm, valid = sets
    cfg = TrainConfig(method="pkd", **{**CFG, "patience": 1})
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
    lfs = TrainConfig(method="lfs", **{**CFG, "patience": 1})
    a = jax.jit(make_train(lfs))(key, hp, sys, ptm, valid)
    b = jax.jit(make_train(lfs._replace(stop_after_ramp=True)))(key, hp, sys, ptm, valid)
    assert int(a.stop_epoch) == int(b.stop_epoch)


def _six_members(method: str, seed: int):
    """(cfg, keys, hyper, axes) of 6 members sharing the toy sets, whose learning rates
    (0.02 ... 0.2) make them stop at different epochs."""
    n = 6
    hp = Hyper(*(jnp.stack([jnp.asarray(v, jnp.float32)] * n) for v in hyper(lr=0.1, lam0=0.8, lam1=0.3,
                                                                              lam_steps=20)))
    return (TrainConfig(method=method, **CFG), jax.random.split(jax.random.PRNGKey(seed), n),
            hp._replace(lr=jnp.linspace(0.02, 0.2, n)), (0, 0, None, None, None))


@pytest.mark.parametrize("method", ["lfs", "pkd"])
def test_chunked_compaction_equals_one_call(sets, method):
    sys, ptm, valid = sets
    cfg, keys, hp, axes = _six_members(method, 11)
    n = int(keys.shape[0])
    one, _ = train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, group=None)
    chunked, t = train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, chunk=7)
    stops = np.asarray(one.stop_epoch)
    assert len(set(stops.tolist())) > 2                      # compaction had members to drop
    assert t["chunks"] == -(-stops.max() // 7) and len(t["batch_sizes"]) > 1
    np.testing.assert_array_equal(chunked.stop_epoch, one.stop_epoch)
    np.testing.assert_array_equal(chunked.best_epoch, one.best_epoch)
    np.testing.assert_allclose(chunked.valid_curve, one.valid_curve, rtol=1e-4, atol=1e-6)
    for a, b in zip(jax.tree.leaves((chunked.params, chunked.stats)), jax.tree.leaves((one.params, one.stats))):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="chunk"):
        train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, chunk=0)


@pytest.mark.parametrize("method", ["lfs", "pkd"])
def test_lockstep_groups_equal_separate_calls_and_one_vmapped_call(sets, method):
    """group=1 (members one after another in one jitted call) is the loop over jit(train);
    group=4 of 6 members (the second group padded with 2 repeats) matches the vmapped call as
    batched sums do."""
    sys, ptm, valid = sets
    cfg, keys, hp, axes = _six_members(method, 12)
    n = int(keys.shape[0])
    seq, t1 = train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, group=1)
    train = jax.jit(make_train(cfg))
    for i in range(n):
        single = train(keys[i], jax.tree.map(lambda x: x[i], hp), sys, ptm, valid)
        assert int(seq.stop_epoch[i]) == int(single.stop_epoch)
        np.testing.assert_allclose(seq.valid_curve[i], single.valid_curve, rtol=1e-5, atol=1e-7)
    stops = np.asarray(seq.stop_epoch)
    assert t1["group"] == 1 and t1["member_epochs_at_most"] == t1["member_epochs_useful"] == stops.sum()
    assert t1["member_epochs_one_call"] == n * stops.max()
    one, _ = train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, group=None)
    grouped, t4 = train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, group=4)
    assert t4["member_epochs_at_most"] == 4 * stops[:4].max() + 4 * stops[4:].max()   # 2 members + 2 repeats
    np.testing.assert_array_equal(grouped.stop_epoch, one.stop_epoch)
    np.testing.assert_allclose(grouped.valid_curve, one.valid_curve, rtol=1e-2, atol=2e-4)  # float32 order
    for bad in (0, -1, "x"):
        with pytest.raises(ValueError, match="group"):
            train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, group=bad)
    with pytest.raises(ValueError, match="group"):
        train_many(cfg, keys, hp, sys, ptm, valid, axes=axes, group=2, chunk=5)


def test_auto_group_follows_the_rows_on_a_cpu():
    from pkd_jax.experiment.runner import GROUP_ROWS, resolve_group
    assert jax.default_backend() == "cpu"
    assert resolve_group("auto", 60, 35000) == 1                       # the full study's PKD cell
    assert resolve_group("auto", 60, 5000) == GROUP_ROWS // 5000        # its LfS cell
    assert resolve_group("auto", 30, 300) is None                      # small members: one vmapped call
    assert resolve_group("auto", 60, 35000, chunk=50) is None          # chunks need the vmapped batch
    assert resolve_group(7, 6, 100) is None and resolve_group(None, 6, 100) is None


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
    from pkd_jax.core.losses import masked_loss
    from pkd_jax.core.encoding import encode
    from pkd_jax.core.nets import dual_apply
    from pkd_jax.core.normalisation import normalise_in, normalise_out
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


def test_grid_entry_T_p_equals_training_on_the_first_T_p_teacher_samples(sets):
    sys, ptm, valid = sets
    # 40 epochs: a masked 256-row and a truncated 100-row teacher set sum the same rows in
    # another float32 order (1e-7 apart at first); training amplifies that chaotically after
    # about 50 epochs, by an amount that depends on the CPU's vector width
    cfg = TrainConfig(method="pkd", **{**CFG, "max_epochs": 40})
    hp0 = dict(lr=0.05, lam0=0.9, lam1=0.3, lam_steps=20.0)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    per = lambda s: jax.tree.map(lambda x: jnp.stack([x, x]), s)  # noqa: E731
    grid = with_teacher_sizes([{}, {"lam1": 0.1}], [100], 256)
    assert grid == [{}, {"lam1": 0.1}, {"T_p": 100}, {"lam1": 0.1, "T_p": 100}]
    _, verr, _, res, _ = train_grid(cfg, hp0, grid, keys, per(sys), per(valid), {}, cfg.revolute, per(ptm))
    for g, entry in enumerate(grid):
        n = entry.get("T_p", 256)
        ref, _ = train_many(cfg, keys, hyper(**{**hp0, **{k: v for k, v in entry.items() if k != "T_p"}}),
                            sys, take(ptm, n), valid)
        got = jax.tree.map(lambda x: x[g::len(grid)], res)
        np.testing.assert_array_equal(got.stop_epoch, ref.stop_epoch)
        np.testing.assert_allclose(got.valid_curve, ref.valid_curve, rtol=1e-4, atol=1e-6)
        for a, b in zip(jax.tree.leaves(got.stats), jax.tree.leaves(ref.stats)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert not np.allclose(verr[:, 0], verr[:, 2])      # fewer teacher samples: another model
    with pytest.raises(ValueError, match="T_p"):
        train_grid(cfg, hp0, [{"T_p": 300}], keys, per(sys), per(valid), {}, cfg.revolute, per(ptm))
    with pytest.raises(ValueError, match="T\\^p values"):
        with_teacher_sizes([{}], [0], 256)


def test_teacher_batch_windows_partition_the_teacher_samples(sets):
    """teacher_batch = T^p / 4 with lambda = 1 and a net that cannot move: each epoch's loss is
    L_ptm on a quarter of D_PTM, four consecutive epochs cover it once (their mean is the full-
    batch loss), and the next four repeat the same windows; N >= T^p is the full batch."""
    sys, ptm, valid = sets
    n_p = int(ptm.q.shape[0])
    cfg = TrainConfig(method="pkd", **{**CFG, "max_epochs": 8, "patience": 100})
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


def test_row_buckets_pad_each_group_to_its_own_largest_set():
    from pkd_jax.experiment.runner import row_buckets
    full = np.tile([10, 50, 100, 500, 1000, 5000], 10)              # the full study's PKD cell
    b = row_buckets(full, 30000)
    assert [sorted(set(full[i].tolist())) for i in b] == [[10, 50, 100, 500, 1000], [5000]]
    assert sorted(np.concatenate(b).tolist()) == list(range(60))
    quick = np.tile([10, 100, 1000], 2)                             # too small to pay another compile
    assert [len(i) for i in row_buckets(quick, 5000)] == [6]
    assert [len(i) for i in row_buckets(np.full(7, 64), 0)] == [7]


def test_bucketed_groups_equal_separate_calls_on_their_padded_sets(monkeypatch):
    """Members of 8 and 200 real rows, all padded to 200: the grouped call cuts the small
    members' sets to 8 rows (a bucket of its own), and still trains as jit(train) on the
    padded sets does."""
    cfg = TrainConfig(method="lfs", **{**CFG, "max_epochs": 60})
    big = toy(jax.random.PRNGKey(20), 200)
    sets = [take(big, 8)] * 4 + [big] * 2
    sys = stack(sets)
    valid = stack([take(toy(jax.random.PRNGKey(21), 40), n) for n in (4, 4, 4, 4, 40, 40)])
    keys = jax.random.split(jax.random.PRNGKey(22), 6)
    hp = Hyper(*(jnp.stack([jnp.asarray(v, jnp.float32)] * 6) for v in hyper(lr=0.05)))
    import pkd_jax.experiment.runner as runner
    old = runner.row_buckets
    monkeypatch.setattr(runner, "row_buckets", lambda n, o: old(n, o, min_saved=0))  # small data: split anyway
    res, t = train_many(cfg, keys, hp, sys, None, valid, axes=(0, 0, 0, 0, 0), group=1)
    assert [b["sys_rows"] for b in t["row_buckets"]] == [8, 200] and [b["valid_rows"] for b in t["row_buckets"]] == [4, 40]
    line = runner.describe_timing(t)   # the plan as the sweeps' progress lines print it
    assert "4 members x 8 rows in groups of 1, 2 members x 200 rows in groups of 1" in line, line
    assert f"member-epochs {t['member_epochs_at_most']} run, {int(np.sum(res.stop_epoch))} useful" in line, line
    train = jax.jit(make_train(cfg))
    at = lambda tree, i: jax.tree.map(lambda x: x[i], tree)  # noqa: E731
    for i in range(6):
        single = train(keys[i], at(hp, i), at(sys, i), None, at(valid, i))
        assert int(res.stop_epoch[i]) == int(single.stop_epoch)
        np.testing.assert_allclose(res.valid_curve[i], single.valid_curve, rtol=1e-4, atol=1e-6)
