"""Tests of the simulated MTM (pkd_jax.arms.sim). Small batches: every MJX call here pads to the same
256-row bucket, so the file compiles the MJX program once per dtype (float64, float32)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from pkd_jax.arms import registry, sim
from pkd_jax.arms.mtm import MTM_COMS, MTM_DH, MTM_JOINTS, MTM_LIMITS, MTM_MASSES, mtm_xml_path
from pkd_jax.core.sampling import make_limits, sample_q, within

N = 200  # configurations per check (one 256-row bucket)


@pytest.fixture(scope="module")
def arm():
    return sim.load_arm()


@pytest.fixture(scope="module")
def q64():
    with jax.enable_x64(True):
        q = sample_q(jax.random.key(1), N, MTM_LIMITS, dtype=jnp.float64)
    return np.asarray(q)


def test_arm_facts(arm):
    assert arm.joint_names == MTM_JOINTS
    assert arm.mj_model.nq == 6 and len(arm.qpos_adr) == 6 and len(arm.dof_adr) == 6
    assert MTM_DH.shape == (6, 4) and MTM_MASSES.shape == (6,) and MTM_COMS.shape == (6, 3)
    assert mtm_xml_path().is_file()
    # the MJCF's joint ranges are the package limits
    np.testing.assert_allclose(arm.mj_model.jnt_range[:, 0], MTM_LIMITS.lower, atol=1e-9)
    np.testing.assert_allclose(arm.mj_model.jnt_range[:, 1], MTM_LIMITS.upper, atol=1e-9)
    np.testing.assert_allclose(arm.mj_model.body_mass[1:], MTM_MASSES)


def test_gravity_mjx_equals_dh_and_mujoco(arm, q64):
    with jax.enable_x64(True):
        q = jnp.asarray(q64)
        g_mjx = np.asarray(sim.gravity(arm, q))
        g_dh = np.asarray(sim.gravity_dh(q, MTM_DH, MTM_MASSES, MTM_COMS))
    assert g_mjx.dtype == np.float64 and g_dh.dtype == np.float64
    g_cpu = sim.gravity_mujoco(arm, q64)
    np.testing.assert_allclose(g_mjx, g_dh, atol=1e-5, rtol=0)
    np.testing.assert_allclose(g_mjx, g_cpu, atol=1e-5, rtol=0)
    assert np.abs(g_mjx[:, 0]).max() < 1e-9  # joint 1 axis is vertical
    assert np.abs(g_dh[:, 0]).max() < 1e-9
    # gravity is not trivially small on the other joints
    assert np.sqrt((g_mjx[:, 1:3] ** 2).mean()) > 0.1


def test_passive_mjx_equals_mujoco(arm, q64):
    with jax.enable_x64(True):
        e = np.asarray(sim.passive(arm, jnp.asarray(q64)))
    np.testing.assert_allclose(e, sim.passive_mujoco(arm, q64), atol=1e-9, rtol=0)
    assert np.all(np.sqrt((e**2).mean(0)) > 1e-3)  # every joint carries some cable / spring load


def test_cables_taut_inside_limits(arm, q64):
    m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
    slack_free = m.tendon_lengthspring[:, 1]
    for qi in q64[:100]:
        d.qpos[arm.qpos_adr] = qi
        mujoco.mj_fwdPosition(m, d)
        assert np.all(d.ten_length > slack_free + 1e-3)


def test_holding_torque_decomposes(arm, q64):
    n = q64.shape[0]
    with jax.enable_x64(True):
        q = jnp.asarray(q64)
        one, zero = jnp.ones((n, 6)), jnp.zeros((n, 6))
        t1, t0 = np.asarray(sim.holding_torque(arm, q, one)), np.asarray(sim.holding_torque(arm, q, zero))
        g = np.asarray(sim.gravity(arm, q))
        e = np.asarray(sim.passive(arm, q))
        d = np.asarray(sim.friction_magnitude(arm, q))
        u = np.asarray(jax.random.bernoulli(jax.random.key(3), 0.5, (n, 6)), np.float64)
        tu = np.asarray(sim.holding_torque(arm, q, u))
    np.testing.assert_allclose(t1 - t0, 2 * d, atol=1e-12)
    np.testing.assert_allclose(t1 + t0, 2 * (g + e), atol=1e-12)
    np.testing.assert_allclose(tu, g + e + u * d - (1 - u) * d, atol=1e-12)
    fr = arm.friction
    assert np.all(d >= fr.f0 * (1 - fr.a) - 1e-12) and np.all(d > 0)


def test_disturbance_couples_joints(arm):
    """eps_c and d of one joint change when only another joint moves."""
    base = np.radians([10.0, 15.0, 5.0, 40.0, 30.0, 10.0])
    moves = {  # (joint that moves, joint observed): the cables cross both
        (1, 3): 20.0, (2, 3): -25.0, (4, 3): 60.0, (1, 0): 20.0, (3, 0): 90.0, (5, 4): 25.0,
    }
    rows = [base]
    assert within(base, MTM_LIMITS).all()
    for (k, _), deg in moves.items():
        r = base.copy()
        r[k] += np.radians(deg)
        assert within(r, MTM_LIMITS).all()
        rows.append(r)
    with jax.enable_x64(True):
        q = jnp.asarray(np.stack(rows))
        e = np.asarray(sim.passive(arm, q))
        d = np.asarray(sim.friction_magnitude(arm, q))
    for i, (k, j) in enumerate(moves, start=1):
        assert abs(e[i, j] - e[0, j]) > 2e-4, f"eps_c of joint {j + 1} ignores joint {k + 1}"
        assert abs(d[i, j] - d[0, j]) > 1e-5, f"d of joint {j + 1} ignores joint {k + 1}"


@pytest.mark.slow
def test_gravity_cached_not_recompiled(arm, q64):
    with jax.enable_x64(True):
        sim.gravity(arm, jnp.asarray(q64[:50]))
        fn = sim._terms_fn(arm, jnp.float64)
        size = fn._cache_size()
        sim.gravity(arm, jnp.asarray(q64[:120]))  # same bucket: no new compilation
        assert fn._cache_size() == size
        assert sim._terms_fn(arm, jnp.float64) is fn
        # keyed by the model's content, not the object: a reloaded arm reuses it, a changed one not
        assert sim._terms_fn(sim.load_arm(), jnp.float64) is fn
        changed = sim.load_arm()
        changed.mj_model.body_mass[2] += 0.1
        assert sim._terms_fn(changed, jnp.float64) is not fn


@pytest.mark.slow
def test_make_samples(arm):
    key = jax.random.key(7)
    s1 = sim.make_samples(arm, key, 100)
    s2 = sim.make_samples(arm, key, 100)
    s3 = sim.make_samples(arm, jax.random.key(8), 100)
    for a, b in zip(s1, s2):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert not np.array_equal(np.asarray(s1.q), np.asarray(s3.q))
    assert s1.q.shape == s1.u.shape == s1.tau.shape == (100, 6) and s1.mask.shape == (100,)
    assert all(x.dtype == jnp.float32 for x in s1)
    assert within(np.asarray(s1.q), arm.limits).all()
    assert set(np.unique(np.asarray(s1.u))) <= {0.0, 1.0}
    np.testing.assert_array_equal(np.asarray(s1.mask), 1.0)
    np.testing.assert_allclose(np.asarray(s1.tau), np.asarray(sim.holding_torque(arm, s1.q, s1.u)),
                               atol=1e-6)


def test_make_samples_noise(arm):
    key = jax.random.key(11)
    levels = sim.NoiseLevels(q_std=(0.01,) * 6, tau_std=(0.02, 0.05, 0.05, 0.01, 0.005, 0.005))
    clean = sim.make_samples(arm, key, 250)
    noisy = sim.make_samples(arm, key, 250, levels)
    np.testing.assert_array_equal(np.asarray(clean.u), np.asarray(noisy.u))
    dq = np.asarray(noisy.q - clean.q)
    dt = np.asarray(noisy.tau - clean.tau)  # tau is computed at the true q, then noised
    np.testing.assert_allclose(dq.std(0), levels.q_std, rtol=0.25)
    np.testing.assert_allclose(dt.std(0), levels.tau_std, rtol=0.25)
    assert np.abs(dq.mean(0)).max() < 0.01 / np.sqrt(250) * 4


def test_add_noise_and_defaults():
    lv = sim.NoiseLevels()
    assert len(lv.q_std) == len(lv.tau_std) == 6
    assert all(0 < s < 1e-2 for s in lv.q_std) and all(0 < s < 1e-3 for s in lv.tau_std)
    q = jnp.zeros((4000, 3))
    qn, tn = sim.add_noise(jax.random.key(0), q, q, (0.1, 0.2, 0.0), 0.3)
    np.testing.assert_allclose(np.asarray(qn).std(0), [0.1, 0.2, 0.0], rtol=0.1, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tn).std(0), [0.3] * 3, rtol=0.1)
    qn2, _ = sim.add_noise(jax.random.key(0), q, q, (0.1, 0.2, 0.0), 0.3)
    np.testing.assert_array_equal(np.asarray(qn), np.asarray(qn2))
    with pytest.raises(ValueError, match="q_std"):
        sim.add_noise(jax.random.key(0), q, q, (0.1, 0.2), 0.3)
    with pytest.raises(ValueError, match="tau_std"):
        sim.add_noise(jax.random.key(0), q, q, 0.1, -1.0)


TINY = """<mujoco>
  <worldbody>
    <body name="b1">
      <joint name="{j1}" type="{t1}" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.01"/>
      <body name="b2" pos="0.2 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.01"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_bad_mjcf(tmp_path):
    lim = make_limits([-1, -1], [1, 1], degrees=False)
    path = tmp_path / "tiny.xml"
    path.write_text(TINY.format(j1="shoulder", t1="hinge"))
    arm2 = sim.load_arm(path, ("shoulder", "elbow"), lim)  # loads fine
    assert arm2.n == 2 and np.all(arm2.friction.f0 == 0)
    with pytest.raises(ValueError, match="wrist"):
        sim.load_arm(path, ("shoulder", "wrist"), lim)
    path.write_text(TINY.format(j1="shoulder", t1="slide"))
    with pytest.raises(ValueError, match="shoulder.*not a hinge"):
        sim.load_arm(path, ("shoulder", "elbow"), lim)
    with pytest.raises(ValueError, match="limits"):
        sim.load_arm(None, MTM_JOINTS[:5], MTM_LIMITS)


def test_bad_q(arm):
    q = np.zeros((3, 6))
    with pytest.raises(ValueError, match="5 columns"):
        sim.gravity(arm, np.zeros((3, 5)))
    with pytest.raises(ValueError, match="shape"):
        sim.gravity(arm, np.zeros(6))
    bad = q.copy()
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="finite.*row 1, joint 5"):
        sim.holding_torque(arm, bad, np.zeros((3, 6)))
    with pytest.raises(ValueError, match="u must"):
        sim.holding_torque(arm, q, np.full((3, 6), 0.5))
    with pytest.raises(ValueError, match="u must"):
        sim.holding_torque(arm, q, np.zeros((3, 5)))


@pytest.mark.slow
def test_named_arms_ideal_is_the_packaged_mtm(arm):
    """``load_named("ideal")`` is bit-identical to ``load_arm()``; the twin keeps the gravity (to float32
    rounding: its model compiles to another program)."""
    q = sample_q(jax.random.PRNGKey(11), 40, MTM_LIMITS)
    u = (q > 0).astype(q.dtype)
    ideal = registry.load_named("ideal")
    assert ideal.arm.coupling is None and ideal.noise == sim.NoiseLevels()
    np.testing.assert_array_equal(np.asarray(sim.holding_torque(ideal.arm, q, u)),
                                  np.asarray(sim.holding_torque(arm, q, u)))
    twin = registry.load_named("twin")
    # the same gravity; two models' programs may round differently (float32, 1 ulp)
    np.testing.assert_allclose(np.asarray(sim.gravity(twin.arm, q)), np.asarray(sim.gravity(arm, q)), rtol=1e-5, atol=1e-6)
    assert not np.allclose(np.asarray(sim.passive(twin.arm, q)), np.asarray(sim.passive(arm, q)))
    with pytest.raises(ValueError, match="unknown simulated arm"):
        registry.load_named("mtm")
