"""Tests of the dVRK console's gravity compensation of a gc json (pkd_jax.deploy.console)."""
from __future__ import annotations

import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from conftest import REPO
from pkd_jax.core.files import read_json
from pkd_jax.deploy import console as con
from pkd_jax.deploy.controller import command, make_settings
from pkd_jax.teacher.mlse4pol import PTMParams, from_dvrk_json, ptm_both, ptm_predict

V2 = {"db_vel_vec": [0.02, 0.02, 0.02, 0.01, 0.008, 0.008, 0.01],
      "sat_vec_vec": [0.4, 0.2, 0.2, 0.4, 0.4, 0.2, 0.4],
      "fric_comp_ratio_vec": [0.8, 0.8, 0.8, 0.4, 0.6, 0.6, 1],
      "safe_lower_torque_limit": [-0.2, 0.1, -0.3, -0.2, -0.05, -0.05, 0],
      "safe_upper_torque_limit": [0.2, 0.7, 0.6, 0.2, 0.05, 0.05, 0]}
V1 = {"beta_vel_amplitude": [2, 2, 2, 2, 10, 6, 2],
      "safe_lower_torque_limit": [-1] * 7, "safe_upper_torque_limit": [1] * 7}


def _theta(seed=0) -> PTMParams:
    rng = np.random.default_rng(seed)
    return PTMParams(rng.normal(0, 0.02, 10), rng.normal(0, 0.05, (6, 5)), rng.normal(0, 0.05, (6, 5)))


def _poses(n=64, seed=1):
    return np.random.default_rng(seed).uniform(-0.6, 0.6, (n, 6))


def _wide(gc: dict) -> dict:
    return {**gc, "safe_lower_torque_limit": [-1e3] * 7, "safe_upper_torque_limit": [1e3] * 7}


def test_version_2_alpha_at_the_band_edges_and_inside_the_ramp():
    c = con.make_console(_theta(), {"version": "2.0", "GC_controller": V2})
    # joint 2: db 0.02, sat 0.2, ratio 0.8 (rad/s)
    dq = np.array([0.0, 0.02, -0.02, 0.11, -0.11, 0.2, -0.2, 0.5, -0.5, 0.0201])
    w = con.weight(c, np.outer(dq, np.ones(6)))[:, 1]
    ramp = 0.5 * 0.8 * (0.0201 - 0.02) / 0.18 + 0.5
    np.testing.assert_allclose(w, [0.5, 0.5, 0.5, 0.7, 0.3, 0.9, 0.1, 0.9, 0.1, ramp], atol=1e-12)
    # joint 4: db 0.01, sat 0.4, ratio 0.4: a quarter of the way up the ramp
    dq4 = 0.01 + 0.25 * 0.39
    assert con.weight(c, np.full(6, dq4))[3] == pytest.approx(0.5 + 0.5 * 0.4 * 0.25, abs=1e-12)
    assert con.weight(c, np.full(6, -dq4))[3] == pytest.approx(0.5 - 0.5 * 0.4 * 0.25, abs=1e-12)


def test_version_1_beta_in_the_source_branch_order():
    c = con.make_console(_theta(), {"version": "1.0", "GC_controller": V1})
    dq = np.array([0.0, 1.0, -1.0, 2.0, -2.0, -2.5, 4.0, 6.0])   # joint 1: A = 2 rad/s
    b = con.weight(c, np.outer(dq, np.ones(6)))[:, 0]
    s = np.sin(np.pi / 4) / 2
    # above A the source's first branch (1) is overwritten by the sine: 2 A -> 0.5, 3 A -> 0
    np.testing.assert_allclose(b, [0.5, 0.5 + s, 0.5 - s, 1.0, 0.0, 0.0, 0.5, 0.0], atol=1e-12)


def test_the_clamp_per_joint():
    c = con.make_console(_theta(), {"version": 2, "GC_controller": V2})
    tau = np.array([[0.3, 0.05, 0.0, -0.3, 0.05, -0.06], [-0.3, 0.8, 0.7, 0.1, -0.051, 0.0]])
    out = con.limit(c, tau)
    np.testing.assert_allclose(out, [[0.2, 0.1, 0.0, -0.2, 0.05, -0.05], [-0.2, 0.7, 0.6, 0.1, -0.05, 0.0]])
    np.testing.assert_array_equal(con.clamped(c, tau), [[1, 1, 0, 1, 0, 1], [1, 1, 1, 0, 1, 0]])


def test_gravity_and_directions_equal_the_teacher():
    theta, q = _theta(), _poses()
    c = con.make_console(theta, {"version": 2, "GC_controller": V2})
    tp, tn = (np.asarray(t) for t in ptm_both(PTMParams(*(jnp.asarray(t, jnp.float32) for t in theta)),
                                              jnp.asarray(q, jnp.float32)))
    cp, cn = con.directions(c, q)
    np.testing.assert_allclose(cp, tp, atol=2e-5)
    np.testing.assert_allclose(cn, tn, atol=2e-5)


def test_version_2_with_ratio_1_at_saturation_is_eq20_in_that_direction():
    theta, q = _theta(2), _poses(seed=3)
    gc = {**_wide(V2), "fric_comp_ratio_vec": [1.0] * 7}
    c = con.make_console(theta, {"version": 2, "GC_controller": gc})
    sat = np.asarray(gc["sat_vec_vec"][:6])
    th32 = PTMParams(*(jnp.asarray(t, jnp.float32) for t in theta))
    for sign, u in ((1.0, 1.0), (-1.0, 0.0)):
        want = np.asarray(ptm_predict(th32, jnp.asarray(q, jnp.float32), jnp.full(q.shape, u, jnp.float32)))
        np.testing.assert_allclose(con.compute(c, q, sign * sat), want, atol=2e-5)
        np.testing.assert_allclose(con.compute(c, q, sign * 3 * sat), want, atol=2e-5)
    # the modes: moving at saturation in the row's direction is eq. 20 there
    u = (np.random.default_rng(4).random(q.shape) > 0.5).astype(float)
    tp, tn = con.directions(c, q)
    np.testing.assert_allclose(con.mode_output(c, "moving", tp, tn, u), con.mode_output(c, "eq20", tp, tn, u),
                               atol=1e-12)


@pytest.mark.parametrize("version,gc", [(2, V2), (1, {**V1, **{f: V2[f] for f in con.LIMIT_FIELDS}})])
def test_at_rest_the_console_is_the_controller_eq23_with_dq_0_clamped_by_the_same_limits(version, gc):
    theta, q = _theta(5), _poses(seed=6) * 2.0
    c = con.make_console(theta, {"version": version, "GC_controller": gc})
    tp, tn = con.directions(c, q)
    s = make_settings([0.02] * 6, [0.2] * 6, [0.8] * 6, c.lower, c.upper)
    want = np.asarray(command(jnp.asarray(tp), jnp.asarray(tn), jnp.zeros(q.shape), s))
    got = con.compute(c, q, np.zeros(q.shape))
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert con.clamped(c, con.compute(c, q, 0.0, clamp=False)).any()   # the clamp is exercised


def test_the_console_refuses_what_its_source_refuses():
    theta = _theta()
    with pytest.raises(ValueError, match="db_vel_vec"):
        con.make_console(theta, {"version": "2.0", "GC_controller": {k: v for k, v in V2.items() if k != "db_vel_vec"}})
    with pytest.raises(ValueError, match="beta_vel_amplitude"):
        con.make_console(theta, {"version": "1.0", "GC_controller": V2})
    with pytest.raises(ValueError, match="version"):
        con.make_console(theta, {"version": "3.0", "GC_controller": V2})
    with pytest.raises(ValueError, match="safe_upper_torque_limit"):
        con.make_console(theta, {"version": 1, "GC_controller": {**V1, "safe_upper_torque_limit": []}})
    with pytest.raises(ValueError, match="mode"):
        con.mode_velocity(con.make_console(theta, {"version": 1, "GC_controller": V1}), "idle", np.ones((1, 6)))


def test_the_shared_arms_jsons_load(data_dir):
    for arm, version in (("MTML_34863", 2), ("MTML_41878", 1)):
        path = data_dir / arm / "real" / f"gc-{arm.replace('_', '-')}.json"
        c = con.make_console(from_dvrk_json(path), read_json(path), str(path))
        assert c.version == version
        q = _poses(8)
        out = con.compute(c, q, np.zeros(q.shape))
        assert np.all(out <= c.upper) and np.all(out >= c.lower)


def test_the_console_imports_no_jax():
    code = ("import sys; import pkd_jax.deploy.console; "
            "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'jaxlib'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
