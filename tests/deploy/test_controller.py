"""Tests of the gravity-compensation controller (paper eq. 21-23), pkd_jax.deploy.controller."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.encoding import encode, encoded_dim
from pkd_jax.core.model import predict_both
from pkd_jax.core.nets import dual_both, dual_init
from pkd_jax.core.normalisation import Stats, normalise_in
from pkd_jax.deploy import controller as gc
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_both

REV = (True,) * 6


@pytest.fixture(scope="module")
def settings():
    s, defaulted = gc.settings_from_dvrk(None)
    assert set(defaulted) == set(gc.FIELDS)
    return s


def test_settings_conversion_from_velocities():
    d = {"db_vel_vec": [0.02, 0.02, 0.02, 0.01, 0.008, 0.008, 0.01],
         "sat_vec_vec": [0.4, 0.2, 0.2, 0.4, 0.4, 0.2, 0.4],
         "fric_comp_ratio_vec": [0.8, 0.8, 0.8, 0.4, 0.6, 0.6, 1],
         "safe_upper_torque_limit": [0.06, 0.7, 0.6, 0.1, 0.04, 0.03, 0],
         "safe_lower_torque_limit": [-0.06, 0.3, 0.1, -0.15, -0.04, -0.03, 0]}
    s, defaulted = gc.settings_from_dvrk(d, period=0.002)
    assert defaulted == []
    np.testing.assert_allclose(s.dq_db, np.array(d["db_vel_vec"][:6]) * 0.002)
    np.testing.assert_allclose(s.dq_sat, np.array(d["sat_vec_vec"][:6]) * 0.002)
    np.testing.assert_allclose(s.alpha, d["fric_comp_ratio_vec"][:6])
    np.testing.assert_allclose(s.tau_upper, d["safe_upper_torque_limit"][:6])
    # the ramp on per-tick dq equals the dVRK ramp on the finite-difference velocity
    vel = np.linspace(-0.5, 0.5, 101)[:, None] * np.ones(6)
    x = np.asarray(gc.xi(vel * 0.002, s))
    db, sat, r = (np.array(d[k][:6]) for k in ("db_vel_vec", "sat_vec_vec", "fric_comp_ratio_vec"))
    alpha_dvrk = np.where(vel >= sat, 0.5 + 0.5 * r, np.where(vel <= -sat, 0.5 - 0.5 * r, np.where(
        np.abs(vel) <= db, 0.5, 0.5 + 0.5 * r * np.sign(vel) * (np.abs(vel) - db) / (sat - db))))
    np.testing.assert_allclose(x, 2 * alpha_dvrk - 1, atol=1e-6)
    # another period scales the per-tick thresholds
    s2, _ = gc.settings_from_dvrk(d, period=0.001)
    np.testing.assert_allclose(s2.dq_db, 0.5 * np.asarray(s.dq_db))


def test_settings_partial_defaults_and_malformed():
    s, defaulted = gc.settings_from_dvrk({"safe_upper_torque_limit": [1] * 7, "safe_lower_torque_limit": [-1] * 7})
    assert defaulted == ["db_vel_vec", "sat_vec_vec", "fric_comp_ratio_vec"]
    np.testing.assert_allclose(s.dq_db, np.array(gc.DVRK_DEFAULTS["db_vel_vec"]) * gc.CONTROL_PERIOD)
    for field, bad in (("db_vel_vec", "fast"), ("sat_vec_vec", [0.1, 0.2]), ("fric_comp_ratio_vec", [np.nan] * 7),
                       ("sat_vec_vec", [0.001] * 7), ("fric_comp_ratio_vec", [1.5] * 7),
                       ("safe_lower_torque_limit", [2.0] * 7)):
        with pytest.raises(ValueError, match=field):
            gc.settings_from_dvrk({field: bad})
    with pytest.raises(ValueError, match="period"):
        gc.settings_from_dvrk(None, period=0.0)


def test_real_json_settings(data_dir):
    got = {}
    for p in sorted(data_dir.glob("*/real/gc-*.json")):
        s, defaulted = gc.settings_from_dvrk(json.loads(p.read_text())["GC_controller"])
        got[p.parent.parent.name] = defaulted
        assert s.n == 6
    assert got.get("MTML_34863") == []
    assert set(got.get("MTML_41878", [])) == {"db_vel_vec", "sat_vec_vec", "fric_comp_ratio_vec"}


def test_xi_ramp_continuous_at_deadband_and_saturation(settings):
    s = settings
    db, sat, alpha = (np.asarray(a) for a in (s.dq_db, s.dq_sat, s.alpha))
    eps = 1e-9 * sat
    for sign in (1.0, -1.0):
        with jax.enable_x64(True):
            lo = np.asarray(gc.xi(jnp.asarray(sign * (db - eps)), s))
            hi = np.asarray(gc.xi(jnp.asarray(sign * (db + eps)), s))
            np.testing.assert_allclose(lo, 0.0, atol=0)
            np.testing.assert_allclose(hi, 0.0, atol=1e-7)
            below = np.asarray(gc.xi(jnp.asarray(sign * (sat - eps)), s))
            above = np.asarray(gc.xi(jnp.asarray(sign * (sat + eps)), s))
            np.testing.assert_allclose(below, sign * alpha, atol=1e-7)
            np.testing.assert_allclose(above, sign * alpha, atol=0)
            mid = np.asarray(gc.xi(jnp.asarray(sign * 0.5 * (db + sat)), s))
            np.testing.assert_allclose(mid, sign * 0.5 * alpha, atol=1e-12)
    # monotone and bounded over a fine sweep (no jumps: max step ~ slope * grid step)
    with jax.enable_x64(True):
        grid = jnp.linspace(-2, 2, 40001)[:, None] * jnp.asarray(sat)
        x = np.asarray(gc.xi(grid, s))
    assert np.all(np.diff(x, axis=0) >= -1e-15)
    assert np.all(np.abs(x) <= alpha + 1e-15)
    slope = alpha / (sat - db)
    step = 4 * sat / 40000
    assert np.all(np.abs(np.diff(x, axis=0)) <= slope * step * (1 + 1e-6))


def test_deadband_gives_configuration_part_exactly(settings):
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)
    tp = 0.3 * jax.random.normal(k1, (50, 6))
    tn = 0.3 * jax.random.normal(k2, (50, 6))
    dq = jax.random.uniform(k3, (50, 6), minval=-1, maxval=1) * jnp.asarray(settings.dq_db, jnp.float32)
    wide = gc.with_limits(settings, -10, 10)
    u = np.asarray(gc.command(tp, tn, dq, wide))
    np.testing.assert_array_equal(u, np.asarray(0.5 * (tp + tn)))
    # saturated positive motion: tau_c + alpha tau_d; negative: tau_c - alpha tau_d
    a = jnp.asarray(settings.alpha, jnp.float32)
    fast = 10 * jnp.asarray(settings.dq_sat, jnp.float32) * jnp.ones((50, 6))
    tc, td = gc.split(tp, tn)
    np.testing.assert_allclose(np.asarray(gc.command(tp, tn, fast, wide)), np.asarray(tc + a * td), atol=1e-7)
    np.testing.assert_allclose(np.asarray(gc.command(tp, tn, -fast, wide)), np.asarray(tc - a * td), atol=1e-7)
    # alpha = 1 at saturation reproduces the dual net's own selection (eq. 19)
    one = wide._replace(alpha=np.ones(6))
    np.testing.assert_allclose(np.asarray(gc.command(tp, tn, fast, one)), np.asarray(tp), atol=1e-7)
    np.testing.assert_allclose(np.asarray(gc.command(tp, tn, -fast, one)), np.asarray(tn), atol=1e-7)


def test_limits_hold(settings):
    s = gc.with_limits(settings, [-0.1, 0.2, -0.3, -0.05, -0.02, -0.01], [0.1, 0.5, 0.3, 0.05, 0.02, 0.01])
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(1), 3)
    tp = 2 * jax.random.normal(k1, (500, 6))
    tn = 2 * jax.random.normal(k2, (500, 6))
    dq = jax.random.normal(k3, (500, 6)) * 0.002
    u = np.asarray(gc.command(tp, tn, dq, s))
    lo, hi = np.asarray(s.tau_lower, np.float32), np.asarray(s.tau_upper, np.float32)
    assert np.all(u >= lo) and np.all(u <= hi)
    assert np.any(u == lo) and np.any(u == hi)  # the clamp is active, not vacuous
    inside = (np.asarray(0.5 * (tp + tn)) > lo) & (np.asarray(0.5 * (tp + tn)) < hi)
    assert inside.any()


def test_nan_raises_eager_and_never_nan_under_jit(settings):
    tp = jnp.zeros((2, 6)).at[1, 2].set(0.2)
    tn = jnp.zeros((2, 6))
    dq = jnp.zeros((2, 6))
    with pytest.raises(ValueError, match="dq"):
        gc.command(tp, tn, dq.at[0, 3].set(jnp.nan), settings)
    with pytest.raises(ValueError, match="tau_pos"):
        gc.command(tp.at[0, 0].set(jnp.inf), tn, dq, settings)
    with pytest.raises(ValueError, match="joints"):
        gc.command(tp[:, :5], tn[:, :5], dq, settings)
    f = jax.jit(lambda a, b, c: gc.command(a, b, c, settings))
    u = np.asarray(f(tp.at[0, 0].set(jnp.nan), tn, dq.at[1, 2].set(jnp.nan)))
    assert np.all(np.isfinite(u))
    assert u[0, 0] == np.clip(0.0, settings.tau_lower[0], settings.tau_upper[0])
    assert np.isclose(u[1, 2], 0.1)  # NaN dq -> dead band -> tau_c


def test_normalised_form_equals_newton_metre_form(settings):
    key = jax.random.PRNGKey(3)
    k1, k2, k3, k4 = jax.random.split(key, 4)
    params = dual_init(k1, (encoded_dim(REV), 16, 16, 6))
    stats = Stats(0.1 * jax.random.normal(k2, (12,)), 1 + 0.2 * jax.random.uniform(k2, (12,)),
                  0.3 * jax.random.normal(k3, (6,)), 0.05 + 0.2 * jax.random.uniform(k3, (6,)))
    q = jax.random.uniform(k4, (64, 6), minval=-1, maxval=1)
    dq = jax.random.normal(k4, (64, 6)) * jnp.asarray(settings.dq_sat, jnp.float32)
    wide = gc.with_limits(settings, -10, 10)
    na_p, na_n = dual_both(params, normalise_in(stats, encode(q, REV)))
    u_norm = gc.command_normalised(na_p, na_n, dq, wide, stats)
    u_nm = gc.command(*predict_both(params, stats, q, REV), dq, wide)
    np.testing.assert_allclose(np.asarray(u_norm), np.asarray(u_nm), atol=2e-6)
    np.testing.assert_allclose(np.asarray(gc.model_command(params, stats, q, dq, REV, wide)),
                               np.asarray(u_nm), atol=0)


def test_same_policy_for_the_ptm(settings):
    key = jax.random.PRNGKey(4)
    th = PTMParams(jax.random.normal(key, (10,)) * 0.01, jax.random.normal(key, (6, 5)) * 0.01,
                   jax.random.normal(jax.random.fold_in(key, 1), (6, 5)) * 0.01)
    q = jax.random.uniform(key, (10, 6), minval=-0.5, maxval=0.5)
    dq = jnp.full((10, 6), 1.0)  # saturated positive motion
    wide = gc.with_limits(settings, -10, 10)
    tp, tn = ptm_both(th, q)
    want = 0.5 * (tp + tn) + jnp.asarray(settings.alpha, jnp.float32) * 0.5 * (tp - tn)
    np.testing.assert_allclose(np.asarray(gc.ptm_command(th, q, dq, wide)), np.asarray(want), atol=1e-6)


def test_default_settings_for_any_number_of_joints():
    """default_settings(n): the dVRK defaults of the first n joints; beyond the MTM's six, the
    last (wrist) joint's values repeated."""
    from pkd_jax.deploy.controller import default_settings, settings_from_dvrk
    three, _ = default_settings(3)
    ref, _ = settings_from_dvrk(None, 3)
    for a, b in zip(three, ref):
        np.testing.assert_array_equal(a, b)
    seven, defaulted = default_settings(7)
    six, _ = settings_from_dvrk(None, 6)
    assert seven.n == 7 and set(defaulted) == set(gc.DVRK_DEFAULTS)
    for a, b in zip(seven, six):
        np.testing.assert_array_equal(np.asarray(a)[:6], b)
        assert np.asarray(a)[6] == np.asarray(b)[5]
    with pytest.raises(ValueError, match="n must be >= 1"):
        default_settings(0)
