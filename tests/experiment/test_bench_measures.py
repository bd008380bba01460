"""The measurements of pkd_jax.experiment.benchmark: the drift of two modes' validation curves,
the timing helpers, the synthetic cell's shapes, the parts of a member-epoch and their FLOP
count, the evaluation's agreement, and the training modes against the loop."""
import jax
import numpy as np
import pytest

from pkd_jax.arms.mtm import MTM_LIMITS
from pkd_jax.core.types import Samples
from pkd_jax.experiment.benchmark import (
    CELL_SIZES,
    VALID_ROWS,
    best_loss_rel_diff,
    best_seconds,
    divergence,
    epoch_parts,
    evaluation_times,
    per_member_epoch,
    synthetic_cell,
    synthetic_samples,
    time_calls,
    training_modes,
)


def test_divergence_known_values():
    ref = np.array([[1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 2.0, np.nan]])
    cur = np.array([[1.0, 1.0005, 1.01, 1.1], [2.0, 2.0, 2.0, np.nan]])
    g = divergence(cur, ref)
    assert g["max_rel_epoch_1"] == 0.0
    np.testing.assert_allclose(g["max_rel_epoch_10"], 0.1)      # 4 epochs only: the last one
    np.testing.assert_allclose(g["max_rel_last"], 0.1)          # the last epoch any member ran
    assert g["first_epoch_over_1e-3"] == [3, None]              # 1-based; member 2 never differs


def test_divergence_of_identical_curves_is_zero():
    c = np.array([[3.0, 2.0, 1.5, np.nan], [4.0, 1.0, 0.5, 0.25]])
    assert divergence(c, c.copy()) == {"max_rel_epoch_1": 0.0, "max_rel_epoch_10": 0.0, "max_rel_last": 0.0,
                                       "first_epoch_over_1e-3": [None, None]}


def test_divergence_ignores_epochs_after_a_stop():
    ref = np.array([[1.0, 1.0, np.nan]])
    cur = np.array([[1.0, 1.0, 5.0]])   # after the loop's stop: not compared
    g = divergence(cur, ref)
    assert g["max_rel_last"] == 0.0 and g["first_epoch_over_1e-3"] == [None]


def test_best_loss_difference_known_value():
    curves = np.array([[3.0, 1.0, 2.0], [4.0, 2.0, np.nan]])    # best 1.0 and 2.0
    np.testing.assert_allclose(best_loss_rel_diff(curves, [1.1, 2.0]), 0.1)
    assert best_loss_rel_diff(curves, [1.0, 2.0]) == 0.0


def test_time_calls_warms_up_then_times_each_call():
    calls = []
    t = time_calls(lambda x: calls.append(x), [(1,), (2,), (3,)], warmup=4)
    assert calls == [1, 2, 3, 1, 1, 2, 3]                        # 4 warm-up calls cycle the inputs
    assert t.shape == (3,) and np.all(t >= 0)


def test_best_seconds_is_the_fastest_call():
    calls = []
    best = best_seconds(lambda: calls.append(1), repeat=5)
    assert len(calls) == 6 and 0 <= best < 0.1                   # one warm-up, 5 timed


def test_synthetic_cell_shapes_and_masks():
    cell = synthetic_cell(8, 20, 7)
    t_s = np.array(CELL_SIZES + CELL_SIZES)[:8]
    assert cell.keys.shape[0] == 8
    assert cell.sys.q.shape == cell.sys.u.shape == cell.sys.tau.shape == (8, 20, 6)
    assert cell.ptm.q.shape == (8, 7, 6) and cell.valid.q.shape == (8, VALID_ROWS, 6)
    np.testing.assert_array_equal(np.asarray(cell.sys.mask).sum(1), np.minimum(t_s, 20))
    np.testing.assert_array_equal(np.asarray(cell.ptm.mask), 1.0)
    np.testing.assert_array_equal(np.asarray(cell.valid.mask).sum(1), np.maximum(2, np.minimum(t_s, VALID_ROWS) // 5))
    assert all(x.shape[0] == 8 for x in jax.tree.leaves(cell.hp))
    assert set(np.unique(np.asarray(cell.sys.u))) == {0.0, 1.0}
    q = np.asarray(cell.sys.q)
    assert q.min() >= -1.5 and q.max() <= 1.5
    # the same cell again: the same values (fixed keys)
    np.testing.assert_array_equal(np.asarray(synthetic_cell(8, 20, 7).sys.tau), np.asarray(cell.sys.tau))


def test_epoch_parts_keys_and_flop_count():
    p = epoch_parts(16)
    assert list(p) == ["forward_both_nets", "loss", "value_and_grad", "dot_16x12x30", "dot_16x12x30_gflops",
                       "dot_16x30x30", "dot_16x30x30_gflops", "dot_16x30x6", "dot_16x30x6_gflops",
                       "dot_weight_grad_30x30", "dot_weight_grad_30x30_gflops", "gflop_per_member_epoch"]
    assert p["gflop_per_member_epoch"] == 2 * 16 * 2 * (3 * (12 * 30 + 900 + 900 + 180) - 12 * 30) / 1e9
    np.testing.assert_allclose(p["dot_16x12x30_gflops"], 2 * 16 * 12 * 30 / p["dot_16x12x30"] / 1e6)
    assert all(v > 0 for v in p.values())


def test_evaluation_members_one_after_another_equal_the_vmapped():
    ev = evaluation_times(3, rows=50)
    assert ev["members"] == 3 and ev["rows"] == 50
    assert ev["max_abs_difference"] < 1e-5 and ev["predict_runs_ms"] > 0 and ev["vmapped_ms"] > 0


@pytest.mark.slow
def test_per_member_epoch_runs_the_requested_grouping():
    r = per_member_epoch(synthetic_cell(2, 20, 10), 3, group=1)
    assert set(r) == {"ms_per_member_epoch", "compile_s", "run_s", "group"}
    assert r["group"] == 1 and r["compile_s"] > 0 and r["ms_per_member_epoch"] > 0


TRAINING_KEYS = {"method", "runs", "T_s", "T_p", "max_epochs", "vmap", "loop", "chunked", "grouped",
                 "ratio_loop_over_grouped_run", "ratio_loop_over_grouped_total", "ratio_chunked_run",
                 "ratio_chunked_total", "chunked_same_stop_epochs", "ratio_total", "ratio_run", "epochs_vmap_max",
                 "epochs_loop_sum", "same_stop_epochs", "stop_epochs_vmap", "stop_epochs_loop",
                 "best_valid_loss_max_rel_diff", "grouped_same_stop_epochs_as_loop", "valid_curve_vs_loop"}
"""The keys of benchmark.json's "training" entry."""


@pytest.mark.slow
def test_training_modes_grouped_by_one_equals_the_loop():
    sys_runs = synthetic_samples(jax.random.PRNGKey(0), 2, 20, real=[10, 20])
    val_runs = synthetic_samples(jax.random.PRNGKey(1), 2, 10, real=[4, 10])
    d = synthetic_samples(jax.random.PRNGKey(2), 1, 300)
    dense = Samples(d.q[0], d.u[0], d.tau[0], d.mask[0])
    t = training_modes(sys_runs, val_runs, dense, MTM_LIMITS, sizes=(10, 20), method="pkd", max_epochs=4,
                       teacher_samples=50, chunk=2, group=1)
    assert set(t) == TRAINING_KEYS
    assert (t["runs"], t["T_s"], t["T_p"], t["grouped"]["group"], t["chunked"]["chunk"]) == (2, [10, 20], 50, 1, 2)
    # a group of one member is the loop's computation: the same curves to the last bit
    g = t["valid_curve_vs_loop"]["grouped"]
    assert g["max_rel_last"] == 0.0 and g["first_epoch_over_1e-3"] == [None, None]
    assert t["grouped_same_stop_epochs_as_loop"] and t["chunked_same_stop_epochs"]
    assert t["valid_curve_vs_loop"]["vmap"]["max_rel_epoch_1"] < 1e-5     # float32 summation order at most
    assert t["epochs_loop_sum"] == sum(t["stop_epochs_loop"]) and max(t["stop_epochs_loop"]) <= 4
