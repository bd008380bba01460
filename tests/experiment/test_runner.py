"""One vmapped training call (pkd_jax.experiment.runner.train_many): chunked compaction, lockstep
groups and row buckets train as separate calls do; the learners' teacher-size grid
(pkd_jax.experiment.learners). The training itself: tests/core/test_train.py."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.train import Hyper, TrainConfig, hyper, make_train
from pkd_jax.experiment.learners import train_grid, with_teacher_sizes
from pkd_jax.experiment.runner import stack, take, train_many
from toy_arm import CFG, toy


@pytest.fixture(scope="module")
def sets():
    return toy(jax.random.PRNGKey(0), 64), toy(jax.random.PRNGKey(1), 256), toy(jax.random.PRNGKey(2), 32)


def _six_members(method: str, seed: int):
    """(cfg, keys, hyper, axes) of 6 members sharing the toy sets, whose learning rates
    (0.02 ... 0.2) make them stop at different epochs."""
    n = 6
    hp = Hyper(*(jnp.stack([jnp.asarray(v, jnp.float32)] * n) for v in hyper(lr=0.1, lam0=0.8, lam1=0.3,
                                                                              lam_steps=20)))
    return (TrainConfig(objective=method, **CFG), jax.random.split(jax.random.PRNGKey(seed), n),
            hp._replace(lr=jnp.linspace(0.02, 0.2, n)), (0, 0, None, None, None))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lfs", "pkd"])
def test_chunked_compaction_equals_one_call(sets, method):
    sys, ptm, valid = sets
    cfg, keys, hp, axes = _six_members(method, 11)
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


@pytest.mark.slow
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


def test_stack_pads_to_the_largest_set(sets):
    sys, ptm, valid = sets
    st = stack([sys, valid])
    assert st.q.shape == (2, 64, 2) and float(st.mask[1].sum()) == 32


@pytest.mark.slow
def test_grid_entry_T_p_equals_training_on_the_first_T_p_teacher_samples(sets):
    sys, ptm, valid = sets
    # 40 epochs: a masked 256-row and a truncated 100-row teacher set sum the same rows in
    # another float32 order (1e-7 apart at first); training amplifies that chaotically after
    # about 50 epochs, by an amount that depends on the CPU's vector width
    cfg = TrainConfig(objective="pkd", **{**CFG, "max_epochs": 40})
    hp0 = dict(lr=0.05, lam0=0.9, lam1=0.3, lam_steps=20.0)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    per = lambda s: jax.tree.map(lambda x: jnp.stack([x, x]), s)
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


def test_row_buckets_pad_each_group_to_its_own_largest_set():
    from pkd_jax.experiment.runner import row_buckets
    full = np.tile([10, 50, 100, 500, 1000, 5000], 10)              # the full study's PKD cell
    b = row_buckets(full, 30000)
    assert [sorted(set(full[i].tolist())) for i in b] == [[10, 50, 100, 500, 1000], [5000]]
    assert sorted(np.concatenate(b).tolist()) == list(range(60))
    quick = np.tile([10, 100, 1000], 2)                             # too small to pay another compile
    assert [len(i) for i in row_buckets(quick, 5000)] == [6]
    assert [len(i) for i in row_buckets(np.full(7, 64), 0)] == [7]


@pytest.mark.slow
def test_bucketed_groups_equal_separate_calls_on_their_padded_sets(monkeypatch):
    """Members of 8 and 200 real rows, all padded to 200: the grouped call cuts the small
    members' sets to 8 rows (a bucket of its own), and still trains as jit(train) on the
    padded sets does."""
    cfg = TrainConfig(objective="lfs", **{**CFG, "max_epochs": 60})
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
    at = lambda tree, i: jax.tree.map(lambda x: x[i], tree)
    for i in range(6):
        single = train(keys[i], at(hp, i), at(sys, i), None, at(valid, i))
        assert int(res.stop_epoch[i]) == int(single.stop_epoch)
        np.testing.assert_allclose(res.valid_curve[i], single.valid_curve, rtol=1e-4, atol=1e-6)
