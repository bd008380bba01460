import numpy as np
import pytest

from pkd_jax.core.metrics import rrmse
from pkd_jax.experiment.intervals import bootstrap_difference, bootstrap_row, row_errors, row_value


def _data(rng, m=3, n_poses=120, n=2):
    tau = rng.normal(1.0, 0.5, (n_poses, n))
    pred = tau[None] + rng.normal(0.0, 0.2, (m, n_poses, n))
    return pred, tau


def test_row_value_is_the_mean_over_members_of_the_average_rrmse():
    rng = np.random.default_rng(0)
    pred, tau = _data(rng)
    mask = np.ones(len(tau))
    mask[::7] = 0
    want = 100 * np.mean([np.asarray(rrmse(p, tau, mask)).mean() for p in pred])
    assert row_value(row_errors(pred, tau, mask)) == pytest.approx(want, rel=1e-5)


def test_a_row_minus_itself_is_exactly_zero_and_a_worse_row_is_told_apart():
    rng = np.random.default_rng(1)
    pred, tau = _data(rng)
    a = row_errors(pred, tau)
    same = bootstrap_difference(a, a, draws=500)
    assert same["value"] == 0.0 and same["ci95"] == [0.0, 0.0] and not same["excludes_0"]
    worse = row_errors(tau[None] + 1.5 * (pred - tau[None]), tau)
    d = bootstrap_difference(worse, a, draws=500)
    assert d["excludes_0"] and d["ci95"][0] > 0 and d["value"] == pytest.approx(row_value(worse) - row_value(a), abs=1e-3)


def test_the_interval_covers_the_true_rrmse_about_as_often_as_stated():
    """One predictor, errors N(0, s) on torques of constant size c: the true RRMSE is s / c.
    Over 60 independent test splits the 95 % interval holds it on about 95 % of them."""
    rng = np.random.default_rng(2)
    s, c, hits = 0.3, 2.0, 0
    for k in range(60):
        tau = np.full((150, 1), c)
        pred = tau + rng.normal(0, s, tau.shape)
        lo, hi = bootstrap_row(row_errors(pred, tau), draws=800, seed=k)["ci95"]
        hits += lo <= 100 * s / c <= hi
    assert 50 <= hits <= 60


def test_bad_input_names_the_problem():
    with pytest.raises(ValueError, match="do not match"):
        row_errors(np.zeros((2, 5, 3)), np.zeros((5, 2)))
    r = row_errors(np.zeros((1, 5, 2)), np.ones((5, 2)), np.zeros(5))
    with pytest.raises(ValueError, match="no unmasked row"):
        bootstrap_row(r)
    with pytest.raises(ValueError, match="level"):
        bootstrap_row(r, level=1.5)
