"""The latency measurement of the deployable predictor (pkd_jax.deploy.latency): the random
model and ensembles it times, its inputs, JAX's agreement with the numpy predictor, and the
per-call statistics."""
import numpy as np
import pytest

from pkd_jax.deploy import controller
from pkd_jax.deploy.latency import (
    ENSEMBLE_MEMBERS,
    call_inputs,
    call_stats,
    jax_predictors,
    latency_rows,
    max_command_difference,
    random_ensembles,
    random_model_file,
)
from pkd_jax.deploy.numpy_model import load_model

ROW_NAMES = ["numpy predict_both", "numpy command (eq. 21-23)", "jax.jit predict_both -> numpy",
             "jax.jit predict_both (device)", "jax.jit command -> numpy", "numpy residual-ensemble (10) command",
             "numpy ensemble (10) + teacher predict_both", "numpy ensemble (10) + teacher predict_with_spread",
             "numpy residual-ensemble (10) predict_with_spread"]
"""The rows of latency.json, in order."""


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    settings, _ = controller.settings_from_dvrk(None)
    folder = tmp_path_factory.mktemp("latency")
    m = load_model(random_model_file(folder / "random.npz", settings))
    return m, random_ensembles(folder, m, settings)


def test_call_stats_known_values():
    r = call_stats("x", np.arange(1, 11) * 1e-6)               # 1 .. 10 us
    assert r["name"] == "x" and r["calls"] == 10
    np.testing.assert_allclose([r["median_us"], r["p10_us"], r["p99_us"], r["mean_us"]], [5.5, 1.9, 9.91, 5.5])


def test_the_random_model_and_ensembles(model):
    m, ens = model
    assert m.members == 1 and m.ptm is None and m.revolute.tolist() == [True] * 6
    assert set(ens) == {"residual", "with_teacher", "residual_with_teacher"}
    assert all(e.members == ENSEMBLE_MEMBERS for e in ens.values())
    assert ens["residual"].ptm is not None and ens["with_teacher"].ptm is None
    q = np.zeros(6)
    tau, spread = ens["with_teacher"].predict_with_spread(q, np.ones(6))
    assert tau.shape == spread.shape == (6,) and np.all(spread >= 0)
    with pytest.raises(ValueError, match="one member"):
        jax_predictors(ens["residual"])


def test_inputs_are_fixed_and_within_the_limits(model):
    m, _ = model
    qs, dqs, us = call_inputs(m, 50)
    assert qs.shape == dqs.shape == us.shape == (50, 6)
    assert np.all(qs >= m.limits.lower - 1e-6) and np.all(qs <= m.limits.upper + 1e-6)
    assert set(np.unique(us)) <= {0.0, 1.0}
    for a, b in zip((qs, dqs, us), call_inputs(m, 50)):
        np.testing.assert_array_equal(a, b)


def test_jax_agrees_with_the_numpy_predictor_and_every_row_is_timed(model):
    m, ens = model
    jx = jax_predictors(m)
    qs, dqs, us = call_inputs(m, 10)
    assert max_command_difference(m, jx["command"], qs, dqs) < 1e-4        # float32 against float64
    tp, tn = jx["predict_both"](qs[0])
    np.testing.assert_allclose(np.stack([tp, tn]), np.stack(m.predict_both(qs[0])), atol=1e-5)
    rows = latency_rows(m, ens, jx, qs, dqs, us, warmup=1)
    assert [r["name"] for r in rows] == ROW_NAMES
    assert all(r["calls"] == 10 and 0 < r["p10_us"] <= r["median_us"] <= r["p99_us"] for r in rows)
