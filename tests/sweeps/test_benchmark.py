"""sweeps/benchmark.py's comparison of a mode's validation curves with the loop's."""

import numpy as np


def test_divergence_known_values(sweep):
    benchmark = sweep("benchmark")
    ref = np.array([[1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 2.0, np.nan]])
    cur = np.array([[1.0, 1.0005, 1.01, 1.1], [2.0, 2.0, 2.0, np.nan]])
    g = benchmark._divergence(cur, ref)
    assert g["max_rel_epoch_1"] == 0.0
    np.testing.assert_allclose(g["max_rel_epoch_10"], 0.1)      # 4 epochs only: the last one
    np.testing.assert_allclose(g["max_rel_last"], 0.1)          # the last epoch any member ran
    assert g["first_epoch_over_1e-3"] == [3, None]              # 1-based; member 2 never differs


def test_divergence_ignores_epochs_after_a_stop(sweep):
    benchmark = sweep("benchmark")
    ref = np.array([[1.0, 1.0, np.nan]])
    cur = np.array([[1.0, 1.0, 5.0]])   # after the loop's stop: not compared
    g = benchmark._divergence(cur, ref)
    assert g["max_rel_last"] == 0.0 and g["first_epoch_over_1e-3"] == [None]
