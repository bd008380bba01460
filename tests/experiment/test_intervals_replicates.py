"""Bootstrap rows that are means over replicates (pkd_jax.experiment.intervals): one replicate is
the plain row, the value is the mean over replicates, and the interval widens with the spread
between replicates."""
import numpy as np
import pytest

from pkd_jax.experiment.intervals import (
    bootstrap_difference,
    bootstrap_replicates,
    bootstrap_replicates_difference,
    bootstrap_row,
    row_errors,
    row_value,
)


def _rep(rng, tau, m=3, s=0.2, bias=0.0):
    return row_errors(tau[None] + bias + rng.normal(0.0, s, (m,) + tau.shape), tau)


def test_one_replicate_is_the_plain_bootstrap():
    rng = np.random.default_rng(0)
    tau = rng.normal(1.0, 0.5, (80, 2))
    a, b = _rep(rng, tau), _rep(rng, tau, s=0.3)
    assert bootstrap_replicates([a], draws=300, seed=4) == {**bootstrap_row(a, draws=300, seed=4), "replicates": 1}
    assert bootstrap_replicates_difference([a], [b], draws=300, seed=4) == bootstrap_difference(a, b, draws=300,
                                                                                               seed=4)


def test_the_value_is_the_mean_over_replicates_and_their_spread_widens_the_interval():
    rng = np.random.default_rng(1)
    tau = rng.normal(1.0, 0.5, (200, 2))
    alike = [_rep(rng, tau, s=0.2) for _ in range(4)]
    apart = [_rep(rng, tau, s=s) for s in (0.1, 0.2, 0.3, 0.4)]
    r = bootstrap_replicates(apart, draws=500)
    assert r["value"] == pytest.approx(np.mean([row_value(x) for x in apart]), abs=1e-3)
    assert r["replicates"] == 4 and r["ci95"][0] <= r["value"] <= r["ci95"][1]
    width = lambda x: x["ci95"][1] - x["ci95"][0]  # noqa: E731
    assert width(r) > 2 * width(bootstrap_replicates(alike, draws=500))
    same = bootstrap_replicates_difference(apart, apart, draws=300)
    assert same["value"] == 0.0 and same["ci95"] == [0.0, 0.0]          # paired over replicates and members
    d = bootstrap_replicates_difference(apart, [_rep(rng, tau, s=0.05)], draws=300)
    assert d["excludes_0"] and d["ci95"][0] > 0


def test_replicates_of_another_split_are_refused():
    rng = np.random.default_rng(2)
    tau = rng.normal(1.0, 0.5, (50, 2))
    with pytest.raises(ValueError, match="not on the same test split"):
        bootstrap_replicates([_rep(rng, tau), _rep(rng, tau[:40])], draws=100)
    with pytest.raises(ValueError, match="no replicate"):
        bootstrap_replicates([], draws=100)
