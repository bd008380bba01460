"""The second simulated arm (pkd_jax/arms/models/arm7.xml), the generic DH potential basis of the
teacher (pkd_jax.teacher.dh_basis) and a smoke run of sweeps/data_efficiency.py --arm arm7.

Every MJX call pads to one 256-row bucket, so the file compiles the arm's MJX program once per
dtype (float64 here, float32 in the smoke run)."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from pkd_jax.arms import sim
from pkd_jax.arms.arm7 import ARM7_COMS, ARM7_DH, ARM7_JOINTS, ARM7_LIMITS, ARM7_MASSES, arm7_xml_path, load_arm7
from pkd_jax.arms.mtm import MTM_COMS, MTM_DH, MTM_LIMITS, MTM_MASSES
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.sampling import sample_q, within
from pkd_jax.studies.data_efficiency import StudyConfig
from pkd_jax.studies.sim_arms import ArmChoice
from pkd_jax.teacher.dh_basis import basis_columns, dh_potential_basis, lumped_parameters
from pkd_jax.teacher.mlse4pol import gravity_regressor, identify, ptm_predict

N = 200  # configurations per check (one 256-row bucket)


@pytest.fixture(scope="module")
def arm():
    return load_arm7()


@pytest.fixture(scope="module")
def terms(arm):
    """float64 q, u and the MJX terms g, eps_c, d, tau at N random configurations; q2, g2 at
    N others."""
    with jax.enable_x64(True):
        q = sample_q(jax.random.key(1), N, ARM7_LIMITS, dtype=jnp.float64)
        u = jax.random.bernoulli(jax.random.key(2), 0.5, q.shape).astype(jnp.float64)
        q2 = sample_q(jax.random.key(5), N, ARM7_LIMITS, dtype=jnp.float64)
        out = dict(q=q, u=u, g=sim.gravity(arm, q), eps_c=sim.passive(arm, q),
                   d=sim.friction_magnitude(arm, q), tau=sim.holding_torque(arm, q, u),
                   q2=q2, g2=sim.gravity(arm, q2))
        return {k: np.asarray(v) for k, v in out.items()}


def test_arm_facts(arm):
    assert arm.joint_names == ARM7_JOINTS and arm.n == 7
    assert arm.mj_model.nq == 7 and arm7_xml_path().is_file()
    assert ARM7_DH.shape == (7, 4) and ARM7_MASSES.shape == (7,) and ARM7_COMS.shape == (7, 3)
    np.testing.assert_allclose(arm.mj_model.jnt_range[:, 0], ARM7_LIMITS.lower, atol=1e-9)
    np.testing.assert_allclose(arm.mj_model.jnt_range[:, 1], ARM7_LIMITS.upper, atol=1e-9)
    np.testing.assert_allclose(arm.mj_model.body_mass[1:], ARM7_MASSES)
    assert ARM7_LIMITS.coupling is None


@pytest.mark.slow
def test_gravity_mjx_equals_dh(terms):
    with jax.enable_x64(True):
        g_dh = np.asarray(sim.gravity_dh(jnp.asarray(terms["q"]), ARM7_DH, ARM7_MASSES, ARM7_COMS))
    assert terms["g"].dtype == np.float64 and g_dh.dtype == np.float64
    np.testing.assert_allclose(terms["g"], g_dh, atol=1e-5, rtol=0)
    assert np.abs(terms["g"][:, 0]).max() < 1e-9  # joint 1 is vertical
    assert np.all(np.sqrt((terms["g"][:, 1:] ** 2).mean(0)) > 0.05)  # every other joint carries gravity


@pytest.mark.slow
def test_mjx_equals_plain_mujoco(arm, terms):
    q = terms["q"][:20]
    np.testing.assert_allclose(terms["g"][:20], sim.gravity_mujoco(arm, q), atol=1e-5, rtol=0)
    np.testing.assert_allclose(terms["eps_c"][:20], sim.passive_mujoco(arm, q), atol=1e-8, rtol=0)


@pytest.mark.slow
def test_disturbance_size_cables_taut_and_coupling(arm, terms):
    rms = lambda x: np.sqrt((x ** 2).mean(0))
    ratio = rms(terms["eps_c"])[1:] / rms(terms["g"])[1:]
    assert np.all(ratio[3:] > 0.1) and np.all(ratio[3:] < 0.5), ratio  # joints 5-7: 10-50 % of gravity
    assert np.all(ratio > 0.03), ratio
    assert rms(terms["eps_c"])[0] > 0.5  # joint 1: no gravity, springs and the harness only
    m, d = arm.mj_model, mujoco.MjData(arm.mj_model)
    for qi in terms["q"][:100]:
        d.qpos[arm.qpos_adr] = qi
        mujoco.mj_fwdPosition(m, d)
        assert np.all(d.ten_length > m.tendon_lengthspring[:, 1] + 1e-3)
    # the cables couple joints: eps_c of a joint changes when only another one moves
    base = np.radians([10.0, 30.0, -20.0, 60.0, 20.0, 30.0, 10.0])
    rows = [base]
    for k in (0, 2, 4, 5):
        r = base.copy()
        r[k] += np.radians(30.0)
        rows.append(r)
    assert within(np.stack(rows), ARM7_LIMITS).all()
    e = sim.passive_mujoco(arm, np.stack(rows))
    for i, (k, j) in enumerate([(0, 3), (2, 1), (4, 6), (5, 4)], start=1):
        assert abs(e[i, j] - e[0, j]) > 1e-3, f"eps_c of joint {j + 1} ignores joint {k + 1}"


@pytest.fixture(scope="module")
def mtm_gravity():
    """float64 q and DH gravity of the MTM at 2 x N random configurations (fit, held out)."""
    with jax.enable_x64(True):
        q = sample_q(jax.random.key(4), 2 * N, MTM_LIMITS, dtype=jnp.float64)
        g = sim.gravity_dh(q, MTM_DH, MTM_MASSES, MTM_COMS)
    return np.asarray(q), np.asarray(g)


def _fit_and_test(psi, q, u, tau, q2, u2, tau2) -> np.ndarray:
    """RRMSE per joint on (q2, u2, tau2) of the teacher identified on (q, u, tau), float64
    (same shapes for fit and test: one compilation of the regressor)."""
    th = identify(q, u, tau, psi=psi)
    with jax.enable_x64(True):
        th = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), th)
        return np.asarray(rrmse(ptm_predict(th, jnp.asarray(q2), jnp.asarray(u2), psi), jnp.asarray(tau2)))


@pytest.mark.slow
def test_basis_structure_and_lumped_parameters(terms, mtm_gravity):
    # psi . [m_i, m_i c_i] is the DH potential: its regressor times the true lumped parameters
    # is the gravity torque exactly
    psi = dh_potential_basis(ARM7_DH, drop_constant=False)
    assert len(psi) == 28
    with jax.enable_x64(True):
        reg = np.asarray(gravity_regressor(jnp.asarray(terms["q"]), psi))
    np.testing.assert_allclose(reg @ lumped_parameters(ARM7_MASSES, ARM7_COMS), terms["g"], atol=1e-5)
    # joint 1 vertical -> link 1's 4 columns are constant and dropped; the MTM's base parameters
    # are 10, as many as the hand-derived teacher.psi_mtm has
    assert not set(range(4)) & set(basis_columns(ARM7_DH).tolist())
    assert len(basis_columns(MTM_DH, independent=True)) == 10
    psi = dh_potential_basis(ARM7_DH, independent=True)
    assert len(psi.names) == len(psi.columns) == 12 and "PotentialBasis" in repr(psi)


@pytest.mark.slow
def test_generic_teacher_identifies_pure_gravity(terms, mtm_gravity):
    """Noiseless gravity-only data: the least squares reproduces gravity on held-out
    configurations, for the 7-DOF arm (rank-deficient basis, only constant columns dropped:
    the ridge copes; and base parameters) and for the MTM's DH table."""
    q, u, g = terms["q"], terms["u"], terms["g"]
    q2, g2 = terms["q2"], terms["g2"]
    for independent in (False, True):
        err = _fit_and_test(dh_potential_basis(ARM7_DH, independent=independent), q, u, g, q2, u, g2)
        assert np.all(err[1:] < 1e-3), (independent, err)  # joint 1 carries no gravity (0 / 0)
    qm, gm = mtm_gravity
    um = np.ones((N, 6))
    err = _fit_and_test(dh_potential_basis(MTM_DH, independent=True), qm[:N], um, gm[:N], qm[N:], um, gm[N:])
    assert np.all(err[1:] < 1e-3), err


@pytest.mark.slow
def test_disturbance_is_not_representable(terms):
    """The best LSQ teacher on the full holding torque keeps a structural error > 1 %."""
    psi = dh_potential_basis(ARM7_DH, independent=True)
    err = _fit_and_test(psi, terms["q"], terms["u"], terms["tau"], terms["q"], terms["u"], terms["tau"])
    assert err.mean() > 0.01, err  # even in-sample
    assert err.mean() < 0.3, err  # but it is a good teacher


def test_cli_rejects_impossible_configs():
    with pytest.raises(ValueError, match="larger than the pool"):
        StudyConfig(arm=ArmChoice("arm7"), sizes=(10, 100), pool=50).validate()
    with pytest.raises(ValueError, match="need 0 < --low-bias < --high-bias"):
        StudyConfig(arm=ArmChoice("arm7"), low_bias=60.0, high_bias=50.0).validate()


def test_arm7_is_the_mjcf_study_of_the_packaged_file(capsys, sweep):
    """--arm arm7 is data_efficiency.py --mjcf arm7.xml --disturbance file --facts arm7 --basis dh
    (its --quick sizes: those of an MJCF arm); with --mjcf too: one line, exit 2."""
    data_efficiency = sweep("data_efficiency")
    a = StudyConfig.quick(arm=ArmChoice("arm7")).validate()
    c = a.arm.resolved()
    assert c.mjcf == arm7_xml_path() and (c.disturbance, c.facts, c.basis) == ("file", "arm7", "dh")
    assert (a.seeds, a.sizes, a.test, a.dense, a.T_p, a.max_epochs) == (2, (10, 100, 1000), 1000, 3000, 5000, 300)
    from pkd_jax.experiment.cli import run_cli
    assert run_cli(data_efficiency.main, ["--arm", "arm7", "--out", "x", "--mjcf", "mine.xml"]) == 2
    assert "exclude each other" in capsys.readouterr().err


@pytest.mark.slow
def test_arm7_smoke(tmp_path, sweep):
    # 2 x (20 + 10) + 90 + 100 = 250 rows: one 256-row MJX bucket
    data_efficiency = sweep("data_efficiency")
    args = ["--arm", "arm7", "--out", str(tmp_path), "--seeds", "2", "--sizes", "5", "20", "--teacher-samples", "200",
            "--max-epochs", "5", "--test", "100", "--dense", "90"]
    res = data_efficiency.main(args)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["teachers"] == json.loads(json.dumps(res["teachers"]))
    arm = on_disk["arm"]   # the --mjcf record of the packaged file (--arm arm7 stands for it)
    assert arm["file"] == "arm7.xml" and arm["facts"] == "arm7" and arm["basis"] == "dh" and len(arm["joints"]) == 7
    assert arm["disturbance"] == "file" and arm["generated"] == [] and set(arm["magnitudes"]) >= {"g", "eps_c", "d"}
    for name in ("low_bias", "high_bias"):
        t = on_disk["teachers"][name]
        assert t["T_s"] == [5, 20]
        for m in ("PTM", "LfS", "PKD"):
            assert len(t[m]["avg_mean"]) == 2 and len(t[m]["avg_std"]) == 2
            assert all(np.isfinite(t[m]["avg_mean"]))
            assert all(len(r) == 7 for r in t[m]["per_joint_mean"])
        assert (tmp_path / f"data_efficiency_{name}.png").stat().st_size > 0
    for name, target in (("low_bias", 9.0), ("high_bias", 50.0)):   # bias calibrated on the dense set
        assert abs(on_disk["teachers"][name]["teacher"]["dense_avg_rrmse"] - target) < 0.01
        assert abs(on_disk["teachers"][name]["PTM"]["avg_mean"][0] - target) < 0.25 * target
    assert on_disk["teachers"]["low_bias"]["LfS"] == on_disk["teachers"]["high_bias"]["LfS"]
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert lines[0].startswith("# commit ")
    assert len(lines) == 2 + 2 * 4 * 2 and lines[1].endswith("J7_mean")   # PTM, LfS, PKD, selected
    assert sorted(p.name for p in (tmp_path / "cells").iterdir()) == ["LfS.json", "PKD_high_bias.json",
                                                                        "PKD_low_bias.json"]
