"""The twin replay at rest (pkd_jax.studies.twin.replay): the true tau_c of a simulated arm, and the
three rest figures of a row on known values."""
import jax.numpy as jnp
import numpy as np

from pkd_jax.arms import recorded_grid, sim
from pkd_jax.arms.registry import load_named
from pkd_jax.core.types import Samples
from pkd_jax.studies.twin import replay as rpl


def test_true_rest_is_gravity_plus_the_direction_free_terms():
    arm = load_named("ideal").arm
    q = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 0.5, (7, arm.n)), jnp.float32)
    tc, g = rpl.true_rest(arm, q)
    g_ref, eps_c, d = (np.asarray(x) for x in sim.static_terms(arm, q))
    np.testing.assert_allclose(g, g_ref, atol=1e-6)
    np.testing.assert_allclose(tc, g_ref + eps_c, atol=1e-5)
    assert np.abs(d).max() > 1e-3     # the direction part, which tau_c leaves out, is there


def test_rest_rows_on_known_values():
    tau_c = np.asarray([[1.0, 2.0], [3.0, -2.0]])
    meas = tau_c + np.asarray([[0.5, -0.5], [-0.5, 0.5]])     # +- a hysteresis of 0.5
    s = Samples(jnp.zeros((2, 2)), jnp.ones((2, 2)), jnp.asarray(meas), jnp.ones(2))
    sets = recorded_grid.SimSets(s, s, s, s)
    grav = tau_c / 2
    exact = tau_c[None]
    r = rpl.rest_rows(exact + 0.3, exact - 0.3, exact + 0.3, exact - 0.3, sets, (tau_c, grav))
    assert r["tau_c"]["avg_mean"] == 0.0
    floor = 100 * np.sqrt(0.25 / (meas ** 2).mean(0))
    np.testing.assert_allclose(r["rest"]["per_joint_mean"], floor)
    np.testing.assert_allclose(r["gravity"]["per_joint_mean"], 100 * np.sqrt((grav ** 2).mean(0) / (tau_c ** 2).mean(0)))
