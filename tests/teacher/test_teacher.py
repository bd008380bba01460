import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.metrics import rrmse
from pkd_jax.core.sampling import make_limits, sample_q, within
from pkd_jax.teacher.mlse4pol import (
    PTMParams,
    from_dvrk_json,
    gravity_regressor,
    identify,
    psi_mtm,
    ptm_both,
    ptm_predict,
    sample_ptm,
)

LIM = make_limits([-40, -14, -34, -80, -85, -40], [40, 45, 34, 190, 175, 40], (1, 2), -11, 41)


def random_theta(key):
    k1, k2, k3 = jax.random.split(key, 3)
    return PTMParams(jax.random.normal(k1, (10,)) * 0.05, jax.random.normal(k2, (6, 5)) * 0.02,
                     jax.random.normal(k3, (6, 5)) * 0.02)


def test_gravity_regressor_is_g_times_the_gradient_of_psi():
    with jax.enable_x64(True):
        q = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (3, 6)))
        y = gravity_regressor(q)
        assert y.shape == (3, 6, 10)
        h = 1e-6
        for j in range(6):
            e = jnp.zeros(6).at[j].set(h)
            fd = jax.vmap(lambda x: (psi_mtm(x + e) - psi_mtm(x - e)) / (2 * h))(q)
            np.testing.assert_allclose(y[:, j, :], 9.81 * fd, atol=1e-7)
        np.testing.assert_allclose(y[:, 0, :], 0.0)  # joint 1 axis is vertical


def test_identify_recovers_known_parameters():
    th = random_theta(jax.random.PRNGKey(0))
    q = sample_q(jax.random.PRNGKey(1), 3000, LIM)
    u = (jax.random.uniform(jax.random.PRNGKey(2), q.shape) > 0.5).astype(jnp.float32)
    tau = ptm_predict(th, q, u)
    est = identify(q, u, tau)
    np.testing.assert_allclose(ptm_predict(est, q, u), tau, atol=2e-5)
    # the parameters are only identified up to near-collinear directions (gravity terms vs the
    # low polynomial orders), so check the model itself on configurations it has not seen
    q2 = sample_q(jax.random.PRNGKey(5), 1000, LIM)
    u2 = 1.0 - (jax.random.uniform(jax.random.PRNGKey(6), q2.shape) > 0.5).astype(jnp.float32)
    np.testing.assert_allclose(ptm_predict(est, q2, u2), ptm_predict(th, q2, u2), atol=1e-4)


def test_identify_respects_polynomial_orders():
    th = random_theta(jax.random.PRNGKey(0))
    q = sample_q(jax.random.PRNGKey(1), 500, LIM)
    u = jnp.ones_like(q)
    est = identify(q, u, ptm_predict(th, q, u), degrees=[4, 1, 4, 4, 4, 4])
    assert np.all(np.asarray(est.theta_pos)[1, 2:] == 0)


def test_sample_ptm_inside_own_limits_and_coupling():
    th = random_theta(jax.random.PRNGKey(0))
    s = sample_ptm(jax.random.PRNGKey(3), th, 4000, LIM)
    assert s.q.shape == (4000, 6) and set(np.unique(np.asarray(s.u))) == {0.0, 1.0}
    assert within(np.asarray(s.q), LIM).all()
    assert np.degrees(float(s.q[:, 3].max())) > 150  # joint 4 reaches far past 80 deg (MTMR-like range)
    np.testing.assert_allclose(s.tau, ptm_predict(th, s.q, s.u), rtol=1e-6)
    # deterministic in the key and vmappable over keys
    b = jax.vmap(lambda k: sample_ptm(k, th, 100, LIM))(jax.random.split(jax.random.PRNGKey(3), 2))
    assert b.q.shape == (2, 100, 6)


def test_sample_q_is_uniform_over_the_coupled_region():
    lim = make_limits([0, 0], [1, 1], (0, 1), 0, 1, degrees=False)  # triangle q1 + q2 <= 1
    q = np.asarray(sample_q(jax.random.PRNGKey(0), 20000, lim))
    assert (q.sum(1) <= 1 + 1e-7).all()
    assert np.mean(q[:, 0] < 0.5) == pytest.approx(0.75, abs=0.02)  # area left of 0.5 is 3/4


def test_limits_with_lower_above_upper_are_rejected():
    with pytest.raises(ValueError, match="joint 2 has lower"):
        make_limits([0, 10], [1, 5])


def test_json_ptm_reproduces_the_reference_rrmse(data_dir):
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    for arm, want in (("MTML_34863", 30.9), ("MTML_41878", 29.2)):
        a = load_arm_dir(data_dir / arm)
        th = from_dvrk_json(a.gc_json)
        s = a.splits["random/N40"]
        got = 100 * float(rrmse(ptm_predict(th, s.q, s.u), s.tau).mean())
        assert got == pytest.approx(want, abs=0.1)
        pos, neg = ptm_both(th, s.q)
        np.testing.assert_allclose(ptm_predict(th, s.q, jnp.ones_like(s.q)), pos)


def test_json_without_the_parameters_is_named(tmp_path, data_dir):
    d = json.loads((data_dir / "MTML_34863/real/gc-MTML-34863.json").read_text())
    del d["GC_controller"]["gc_dynamic_params_pos"]
    p = tmp_path / "gc.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="gc_dynamic_params_pos"):
        from_dvrk_json(p)
    d["GC_controller"]["gc_dynamic_params_pos"] = [0.0] * 39
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="40 numbers"):
        from_dvrk_json(p)
    p.write_text(json.dumps({"x": 1}))
    with pytest.raises(ValueError, match="GC_controller"):
        from_dvrk_json(p)
