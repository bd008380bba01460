"""Tests of the calibration of the simulated arms (pkd_jax.studies.twin.calibration, pkd_jax.studies.twin.replay,
pkd_jax.arms.twin / registry, sweeps/calibrate_sim.py)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.io as sio

from pkd_jax.studies.twin import calibration as cal
from pkd_jax.recordings.dfnn4gcc import ArmData
from pkd_jax.arms.mtm import ARMS, MTM_LIMITS
from pkd_jax.arms import twin
from pkd_jax.arms.registry import load_named
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.teacher.mlse4pol import identify, ptm_predict
from pkd_jax.core.types import Samples

import jax

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "dfnn4gcc"
SCRIPT = REPO / "sweeps" / "calibrate_sim.py"


def _ones(n):
    return jnp.ones((n,), jnp.float32)


def test_paired_d_recovers_the_direction_part():
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (50, 6))
    u = rng.integers(0, 2, (50, 6)).astype(float)
    u2 = u.copy()
    u2[:, :3] = 1 - u2[:, :3]            # joints 1-3 flip between the visits, 4-6 do not
    d = 0.1 + 0.05 * q
    base = np.sin(q)
    tau = np.concatenate([base + (2 * u - 1) * d, base + (2 * u2 - 1) * d])
    qq = np.concatenate([q, q + 1e-4])
    got = cal.paired_d(qq, np.concatenate([u, u2]), tau)
    assert got.shape == (50, 6)
    np.testing.assert_allclose(np.sort(got[:, :3], 0), np.sort(d[:, :3], 0), atol=1e-12)
    assert np.all(np.isnan(got[:, 3:]))
    with pytest.raises(ValueError, match="visited twice"):
        cal.paired_d(q, u, tau[:50])


def test_fast_least_squares_equals_identify():
    k = jax.random.PRNGKey(0)
    q = sample_q(k, 600, MTM_LIMITS)
    u = sample_u(jax.random.fold_in(k, 1), 600, 6)
    tau = jnp.sin(2 * q) + 0.1 * (2 * u - 1)
    tr, va = Samples(q[:400], u[:400], tau[:400], _ones(400)), Samples(q[400:], u[400:], tau[400:], _ones(200))
    x, info = cal.fit_on_valid(cal.lsq_ptm(tr, va), np.asarray(tr.tau), np.asarray(va.tau))
    ref = identify(tr.q, tr.u, tr.tau, degrees=[info["degree"]] * 6, ridge=info["ridge"])
    got = ptm_predict(cal.to_params(x, 6), va.q, va.u)
    np.testing.assert_allclose(np.asarray(got), np.asarray(ptm_predict(ref, va.q, va.u)), atol=2e-4)


def test_visit_std_is_the_part_beyond_a_quartic():
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, (4000, 6))
    d = 0.1 + 0.02 * q ** 2 + rng.normal(0, 0.01, q.shape) / np.sqrt(2)
    np.testing.assert_allclose(cal.visit_std(q, d), 0.01, rtol=0.05)


def _fake_arm(name, grid, u):
    s = Samples(jnp.asarray(grid, jnp.float32), jnp.asarray(u, jnp.float32), jnp.zeros(grid.shape), _ones(len(grid)))
    return ArmData(name, {"uniform/N4": s}, MTM_LIMITS, "test", None, None)


def test_grid_pattern_maps_rows_to_the_sim_grid():
    from pkd_jax.core.sampling import grid_configurations
    g = grid_configurations(MTM_LIMITS, 4)
    rng = np.random.default_rng(2)
    perm = rng.permutation(len(g))
    rows = np.concatenate([g[perm], g[perm][::-1]]) + rng.normal(0, 1e-3, (2 * len(g), 6))
    u = rng.integers(0, 2, rows.shape).astype(float)
    idx, u2 = cal.grid_pattern(_fake_arm("MTMR_1", rows, u))
    np.testing.assert_array_equal(idx[:len(g)], perm)
    np.testing.assert_array_equal(u2, u)
    idx_l, u_l = cal.grid_pattern(_fake_arm("MTML_1", rows * np.array([-1, 1, 1, -1, 1, -1]), u))
    np.testing.assert_array_equal(idx_l, idx)                       # mirrored back into the sim arm
    np.testing.assert_array_equal(u_l[:, 0], 1 - u[:, 0])
    with pytest.raises(ValueError, match="grid"):
        cal.grid_pattern(_fake_arm("MTMR_1", rng.uniform(-1, 1, (4 * len(g), 6)), np.ones((4 * len(g), 6))))


def test_named_arms():
    assert ARMS == ("ideal", "twin")
    with pytest.raises(ValueError, match="unknown simulated arm 'nope'.*ideal"):
        load_named("nope")
    c = twin.constants()
    tw = load_named("twin")
    np.testing.assert_allclose(tw.arm.coupling.amp, c["coupling_amp"])
    q = sample_q(jax.random.PRNGKey(3), 5000, MTM_LIMITS)   # a bucket of 8192: where a batched term once went wrong
    from pkd_jax.arms import sim
    g_i, e_i, d_i = (np.asarray(x) for x in sim.static_terms(load_named("ideal").arm, q))
    g_t, e_t, d_t = (np.asarray(x) for x in sim.static_terms(tw.arm, q))
    np.testing.assert_array_equal(g_i, g_t)                           # same kinematics and gravity
    extra = np.asarray(twin.coupled_torque(np.asarray(q, np.float64), twin.coupling(c), xp=np))
    np.testing.assert_allclose(e_t - e_i, extra, atol=1e-5)           # springs + cables + the coupled term
    assert all(f >= 1 for f in tw.static_factor)
    assert np.all(np.asarray(tw.noise.tau_std) > np.asarray(load_named("ideal").noise.tau_std))
    bad = dict(c, visit_std=[-1.0] * 6)
    p = Path(pytest.importorskip("tempfile").mkdtemp()) / "t.json"
    p.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="visit_std"):
        twin.constants(p)


def test_beyond_basis_target_rules():
    """"best": per joint the lower validation RRMSE of the grid fit and the json PTM (an arm
    without a json keeps its grid fit); "grid": the grid fit; only arms with a large enough
    validation split set the target."""
    big = cal.VALID_MIN_ROWS
    real = {"A": {"beyond_basis_valid": [0.6, 0.2, 0.3], "json_ptm_valid": [0.7, 0.1, 0.2], "valid_rows": big},
            "B": {"beyond_basis_valid": [0.4, 0.4, 0.1], "json_ptm_valid": None, "valid_rows": big},
            "C": {"beyond_basis_valid": [0.0, 0.0, 0.0], "json_ptm_valid": [0.0] * 3, "valid_rows": big - 1}}
    for r in real.values():
        r.update(d_ratio=[0.1] * 3, visit_ratio=[0.05] * 3)
    assert cal.beyond_target(real["A"]) == [0.6, 0.1, 0.2]
    assert cal.beyond_target(real["A"], "grid") == [0.6, 0.2, 0.3]
    assert cal.beyond_target(real["B"]) == [0.4, 0.4, 0.1]
    tg = cal.targets(real)
    np.testing.assert_allclose(tg["beyond_basis_valid"], [0.5, 0.25, 0.15])
    assert tg["beyond_basis_arms"] == ["A", "B"] and tg["beyond_basis_rule"] == "best"
    np.testing.assert_allclose(cal.targets(real, "grid")["beyond_basis_valid"], [0.5, 0.3, 0.2])
    with pytest.raises(ValueError, match="unknown beyond-basis rule 'json'"):
        cal.targets(real, "json")


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)


def test_cli_bad_input(tmp_path):
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "no arm folder" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    arm = tmp_path / "MTML_1" / "real" / "random" / "N40" / "D6_SinCosInput" / "data"
    arm.mkdir(parents=True)
    sio.savemat(arm / "x.mat", {"input_mat": np.zeros((3, 18)), "output_mat": np.zeros((3, 6))})
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "MTML_1" in r.stderr and "uniform/N4" in r.stderr
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"), "--arm", "MTMX_9")
    assert r.returncode == 2 and "'MTMX_9'" in r.stderr and "MTML_1" in r.stderr
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"), "--sim", "robot")
    assert r.returncode == 2 and "'robot'" in r.stderr


@pytest.mark.skipif(not (DATA / "MTML_34863").is_dir(), reason="shared real data absent")
def test_quick_run(tmp_path):
    r = _cli("--data", str(DATA), "--out", str(tmp_path), "--quick", "--arm", "MTML_34863", "--sim", "ideal")
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((tmp_path / "calibration.json").read_text())
    real = res["real"]["MTML_34863"]
    assert len(real["rms_tau"]) == 6 and 0.05 < real["d_ratio"][1] < 0.15      # the J2 0.08-0.09
    rp = res["sim"]["ideal"]["replay"]
    assert set(rp) == {"PTM", "LfS", "PKD"} and len(rp["LfS"]["per_joint_mean"]) == 6
    assert rp["PTM"]["avg"] < 20                                                  # the ideal arm is easy
    assert (tmp_path / "calibration.csv").read_text().startswith("#")
    assert (tmp_path / "calibration_d_ratio.png").stat().st_size > 1000
    assert json.loads((tmp_path / "twin.json").read_text())["friction_scale"]
