"""The dVRK tool's identification replayed (pkd_jax.teacher.dvrk_tool_fit): the readings filter
and the dropped poses by hand, exact recovery of known parameters on noise-free synthetic sweeps,
the steps' fixed priors, and the shared MTMR_28002 recording against the json the tool wrote."""
from __future__ import annotations

import json
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from pkd_jax.teacher import dvrk_tool_fit as tf
from pkd_jax.teacher import mlse4pol

SESSION = Path("dvrk-gc") / "MTMR_28002" / "February-12-2019-20_25_04"
CONFIG = {"lse": {"std_filter": 0.3, "g_constant": 9.81,
                  **{f"joint{k}": {"fit_method": "1POL" if k == 2 else "4POL"} for k in range(1, 7)}}}


def sweep(joint, direction, position, effort, commanded=None):
    position = np.asarray(position, float)
    return types.SimpleNamespace(joint=joint, direction=direction, position=position, effort=np.asarray(effort, float),
                                 commanded=position.mean(-1) if commanded is None else commanded)


def true_params(rng, degrees=(4, 1, 4, 4, 4, 4)):
    x = rng.normal(0, 0.05, tf.N_PARAMS)
    for d in (0, 1):
        for j, deg in enumerate(degrees):
            start = tf.N_GRAVITY + d * 30 + 5 * j
            x[start + deg + 1:start + 5] = 0.0
    return x


def synthetic_sweeps(x, rng, n_poses=14, n_held=6, readings=3, tau_of=None):
    """Noise-free sweeps of every joint both ways, the held joints at random angles per sweep,
    every reading of a pose the same; joint k's torques from parameters ``tau_of(k)`` (default x)."""
    out = []
    for j in range(6):
        xj = x if tau_of is None else tau_of(j + 1)
        for h in range(n_held):
            held = rng.uniform(-1.0, 1.0, 7)
            for d in (1, 0):
                path = np.linspace(-1.2, 1.2, n_poses)[:: 1 if d else -1]
                q = np.repeat(held[None], n_poses, 0)
                q[:, j] = path
                a = mlse4pol.design_matrix(q[:, :6], np.full((n_poses, 6), float(d)))
                tau = np.zeros((n_poses, 7))
                tau[:, :6] = (a @ xj).reshape(n_poses, 6)
                rep = lambda z: np.repeat(z[..., None], readings, -1)
                out.append(sweep(j, d, rep(q), rep(tau)))
    return out


# ---- the readings filter, by hand ------------------------------------------------------------

def test_filter_keeps_readings_within_std_filter_sample_std():
    # effort 1, 2, 3, 4, 10: mean 4; sample std sqrt(50 / 4) = 3.536, 0.3 * = 1.061 -> keep 3 and 4
    eff = np.array([[[1.0, 2, 3, 4, 10]]])
    pos = np.array([[[0.1, 0.2, 0.3, 0.4, 0.5]]])
    q, tau, n = tf.filtered_pose(pos, eff, 0.3, ddof=1)
    assert n[0, 0] == 2 and tau[0, 0] == pytest.approx(3.5) and q[0, 0] == pytest.approx(0.35)
    # the port's np.std (n): sqrt(50 / 5) = 3.162, 0.3 * = 0.949 -> keep 4 only
    q, tau, n = tf.filtered_pose(pos, eff, 0.3, ddof=0)
    assert n[0, 0] == 1 and tau[0, 0] == 4.0 and q[0, 0] == pytest.approx(0.4)


def test_filter_floors_std_and_keeps_all_when_none_passes():
    # equal readings: std 0 -> 1e-4, all kept
    q, tau, n = tf.filtered_pose(np.full((1, 1, 4), 0.7), np.full((1, 1, 4), 0.25), 0.3)
    assert n[0, 0] == 4 and tau[0, 0] == 0.25 and q[0, 0] == pytest.approx(0.7)
    # 0, 1: mean 0.5, std 0.707, band +- 0.212 holds neither -> both kept
    q, tau, n = tf.filtered_pose(np.array([[[0.0, 2.0]]]), np.array([[[0.0, 1.0]]]), 0.3)
    assert n[0, 0] == 2 and tau[0, 0] == 0.5 and q[0, 0] == 1.0
    # 0.5, 0.50002, 0.5001: mean 0.50004, std 5.3e-5 floored to 1e-4, band +- 3e-5 keeps
    # 0.50002 only (with the unfloored std the band +- 1.6e-5 would hold none, so all three)
    q, tau, n = tf.filtered_pose(np.zeros((1, 1, 3)), np.array([[[0.5, 0.50002, 0.5001]]]), 0.3)
    assert n[0, 0] == 1 and tau[0, 0] == 0.50002


def test_filter_is_per_joint():
    # joint 0 keeps readings 1, 2 (of 0..3), joint 1 keeps all: the pose's angle of each joint
    # is the mean over that joint's own kept readings
    eff = np.array([[[0.0, 1.0, 1.0, 2.0], [3.0, 3.0, 3.0, 3.0]]])
    pos = np.array([[[10.0, 20.0, 30.0, 40.0], [1.0, 2.0, 3.0, 4.0]]])
    q, tau, n = tf.filtered_pose(pos, eff, 0.3)
    assert n.tolist() == [[2, 4]] and q.tolist() == [[25.0, 2.5]] and tau.tolist() == [[1.0, 3.0]]


# ---- the dropped poses and the safe limits, by hand ------------------------------------------

def test_dropped_poses_and_minmax_limits_on_a_tiny_case():
    rng = np.random.default_rng(1)
    x = true_params(rng)
    sw = synthetic_sweeps(x, rng, n_poses=6, readings=2)
    _, rep = tf.fit(sw, CONFIG)
    # 6 poses a sweep, poses 1, 2 and 6 dropped: 3 rows of each of the 6 held angles a direction
    assert rep.rows == {k: (18, 18) for k in range(6, 0, -1)}
    assert rep.poses_dropped == 3 * len(sw)
    kept = np.concatenate([s.effort[2:5, :, 0] for s in sw])
    np.testing.assert_array_equal(rep.safe_upper, np.round(kept.max(0), 5))
    np.testing.assert_array_equal(rep.safe_lower, np.round(kept.min(0), 5))
    # a wild torque of the swept joint (sweep 0: joint 1) at a dropped pose changes nothing, at a
    # kept pose it moves the fit and the limit
    assert sw[0].joint == 0
    for pose, changes in ((0, False), (1, False), (5, False), (3, True)):
        moved = [types.SimpleNamespace(**vars(s)) for s in sw]
        moved[0].effort = sw[0].effort.copy()
        moved[0].effort[pose, 0, :] += 50.0
        _, r2 = tf.fit(moved, CONFIG)
        assert (not np.array_equal(r2.params, rep.params)) == changes, pose
        assert (r2.safe_upper[0] >= 50.0) == changes, pose


def test_python_variant_keeps_every_pose_and_takes_quantile_limits():
    rng = np.random.default_rng(2)
    sw = synthetic_sweeps(true_params(rng), rng, n_poses=6, readings=2)
    _, rep = tf.fit(sw, CONFIG, variant="python")
    assert rep.rows == {k: (36, 36) for k in range(6, 0, -1)} and rep.poses_dropped == 0
    allt = np.concatenate([s.effort[:, :, 0] for s in sw])
    np.testing.assert_array_equal(rep.safe_upper, np.round(np.quantile(allt, 0.95, axis=0), 5))
    # 21 rows 0..20 of one value each: the 5 % / 95 % quantiles are 1 and 19
    st = tf.settings_from_config(CONFIG, "python")._replace(joints=(1,))
    tiny = [sweep(0, 1, np.zeros((21, 7, 1)), np.arange(21.0)[:, None, None] * np.ones((1, 7, 1)))]
    _, r = tf.fit(tiny, CONFIG, settings=st)
    assert r.safe_upper.tolist() == [19.0] * 7 and r.safe_lower.tolist() == [1.0] * 7


# ---- exact recovery and the steps' priors ----------------------------------------------------

def test_exact_recovery_without_noise():
    rng = np.random.default_rng(3)
    x = true_params(rng)
    theta, rep = tf.fit(synthetic_sweeps(x, rng), CONFIG)
    np.testing.assert_allclose(rep.params, x, rtol=0, atol=1e-10)
    # the PTMParams are the same numbers (float32)
    np.testing.assert_allclose(tf.vector_from_params(theta), x, atol=1e-7)
    assert rep.settings.fit_method[1] == "1POL" and np.all(rep.params[[17, 18, 19, 47, 48, 49]] == 0)


@pytest.mark.parametrize("method, order", [("3POL", 3), ("drift", 0), ("origin", -1)])
def test_fit_method_fixes_higher_coefficients_to_zero(method, order):
    rng = np.random.default_rng(4)
    degrees = (4, 1, 4, max(order, 0), 4, 4) if order >= 0 else (4, 1, 4, 0, 4, 4)
    x = true_params(rng, degrees)
    if order < 0:
        x[[25, 55]] = 0.0                           # origin: joint 4's constants too
    cfg = json.loads(json.dumps(CONFIG))
    cfg["lse"]["joint4"]["fit_method"] = method
    _, rep = tf.fit(synthetic_sweeps(x, rng), cfg)
    cols = np.r_[25:30, 55:60]
    assert np.all(rep.params[cols][np.r_[0:5, 0:5] > order] == 0)
    np.testing.assert_allclose(rep.params, x, atol=1e-10)


def test_earlier_steps_fix_the_parameters_they_identified():
    """Joint 6's step identifies theta_g[8:10]; joint 5's data drawn with other values of them do
    not move them (they are known there), while joint 6's polynomials come from joint 6's rows only."""
    rng = np.random.default_rng(5)
    xa = true_params(rng)
    xb = xa.copy()
    xb[8:10] += 0.02
    xc = xa.copy()
    xc[[35, 36, 65, 66]] += 0.3                     # joint 6's polynomials: in no other joint's torque
    _, rep = tf.fit(synthetic_sweeps(xa, rng, tau_of=lambda k: xa if k == 6 else xb), CONFIG)
    np.testing.assert_allclose(rep.params[8:10], xa[8:10], atol=1e-10)
    assert np.abs(rep.params[6:8] - xa[6:8]).max() > 1e-4      # joint 5's fit absorbs the mismatch
    _, rep = tf.fit(synthetic_sweeps(xa, rng, tau_of=lambda k: xa if k == 6 else xc), CONFIG)
    np.testing.assert_allclose(rep.params, xa, atol=1e-10)


def test_gravity_support_is_the_tools_bool_regressor():
    # analytical_bool_regressor_mat: joint 1 none, joint k >= 2 theta_g[2 (k - 2):10]
    sup = tf.gravity_support()
    want = np.zeros((6, 10), bool)
    for k in range(2, 7):
        want[k - 1, 2 * (k - 2):] = True
    np.testing.assert_array_equal(sup, want)


def test_g_constant_scales_the_gravity_parameters():
    rng = np.random.default_rng(6)
    x = true_params(rng)
    sw = synthetic_sweeps(x, rng)
    cfg = json.loads(json.dumps(CONFIG))
    cfg["lse"]["g_constant"] = 9.81 * 2
    _, rep = tf.fit(sw, cfg)
    np.testing.assert_allclose(rep.params[:10], x[:10] / 2, atol=1e-10)
    np.testing.assert_allclose(rep.params[10:], x[10:], atol=1e-10)


def test_reproduction_report_of_the_true_parameters():
    rng = np.random.default_rng(7)
    x = true_params(rng)
    y = x.copy()
    y[3] *= 1.02                                    # 2 % off: disagrees
    y[20] += 5e-5                                   # under 1e-4 absolute: agrees
    r = tf.reproduction_report(synthetic_sweeps(x, rng), CONFIG, y)
    assert r["n_agree"] == 69 and r["disagree"] == ["theta_g[3]"]
    assert r["max_rel_diff_param"] == "theta_g[3]"
    assert r["max_rel_diff"] == pytest.approx(0.02 / 1.02, rel=1e-6)
    json.dumps(r)                                    # JSON-ready


def test_six_recorded_joints_give_the_same_fit_and_six_limits():
    rng = np.random.default_rng(9)
    sw = synthetic_sweeps(true_params(rng), rng, n_poses=6)
    _, r7 = tf.fit(sw, CONFIG)
    six = [sweep(s.joint, s.direction, s.position[:, :6], s.effort[:, :6]) for s in sw]
    _, r6 = tf.fit(six, CONFIG)
    np.testing.assert_array_equal(r6.params, r7.params)
    np.testing.assert_array_equal(r6.safe_upper, r7.safe_upper[:6])
    with pytest.raises(ValueError, match="mix 6 and 7"):
        tf.fit(six[:-1] + sw[-1:], CONFIG)


def test_bad_input_is_one_clear_line():
    rng = np.random.default_rng(8)
    sw = synthetic_sweeps(true_params(rng), rng, n_poses=6)
    bad = [types.SimpleNamespace(**vars(s)) for s in sw]
    bad[3].effort = sw[3].effort.copy()
    bad[3].effort[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match="sweep 3 .*NaN"):
        tf.fit(bad, CONFIG)
    with pytest.raises(ValueError, match="fit_method must be one of"):
        tf.fit(sw, {"lse": {"std_filter": 0.3, "joint6": {"fit_method": "5POL"}}})
    with pytest.raises(ValueError, match="misses 'lse.std_filter'"):
        tf.fit(sw, {"lse": {"joint6": {"fit_method": "4POL"}}})
    with pytest.raises(ValueError, match="variant must be"):
        tf.fit(sw, CONFIG, variant="octave")
    with pytest.raises(ValueError, match="no rows of joint 3"):
        tf.fit([s for s in sw if s.joint != 2], CONFIG)
    with pytest.raises(ValueError, match=r"shape \(n, 7, R\)"):
        tf.fit([sweep(0, 1, np.zeros((5, 5, 2)), np.zeros((5, 5, 2)))], CONFIG)
    with pytest.raises(ValueError, match="direction must be"):
        tf.fit([sweep(0, 2, np.zeros((5, 7, 2)), np.zeros((5, 7, 2)))], CONFIG)


# ---- the shared MTMR_28002 recording against the json the tool wrote ------------------------

def load_tool_sweeps(folder: Path) -> list:
    """The MATLAB tool's Train_Joint<k>/data_pos|data_neg/*.mat as sweep records (n, 7, R)."""
    out = []
    for k in range(1, 7):
        for d, sub in ((1, "data_pos"), (0, "data_neg")):
            for f in sorted((folder / f"Train_Joint{k}" / sub).glob("*.mat")):
                m = sio.loadmat(str(f))
                out.append(types.SimpleNamespace(
                    joint=k - 1, direction=d, commanded=m["joint_trajectory"].T,
                    position=np.transpose(m["current_position"], (1, 0, 2)),
                    effort=np.transpose(m["desired_effort"], (1, 0, 2))))
    return out


@pytest.fixture(scope="module")
def shared_session(data_dir):
    folder = data_dir.parent / SESSION
    if not folder.is_dir():
        pytest.skip(f"dVRK tool recording not found at {folder}")
    gc = json.loads((folder / "gc-MTMR-28002.json").read_text())
    return folder, load_tool_sweeps(folder), gc


def test_shared_recording_reproduces_the_tools_json(shared_session):
    folder, sweeps, gc = shared_session
    theta, rep = tf.fit(sweeps, gc)
    tool = tf.json_vector(gc)
    # every one of the 70 parameters to 1e-9 relative (the tool's rounding of nothing: doubles)
    np.testing.assert_allclose(rep.params, tool, rtol=1e-9, atol=1e-15)
    assert rep.safe_upper.tolist() == gc["GC_controller"]["safe_upper_torque_limit"]
    assert rep.safe_lower.tolist() == gc["GC_controller"]["safe_lower_torque_limit"]
    # 122 sweeps, 3 poses dropped of each; rows per joint as counted by the tool's slicing
    assert rep.poses_dropped == 3 * len(sweeps) == 366
    assert rep.rows == {6: (266, 266), 5: (369, 369), 4: (301, 301), 3: (770, 770), 2: (490, 490), 1: (980, 980)}
    # the port's choices on the same sweeps give another json
    _, py = tf.fit(sweeps, gc, variant="python")
    assert np.abs(py.params - tool).max() > 0.1


def test_shared_recording_report_and_test_split(shared_session, data_dir):
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    folder, sweeps, gc = shared_session
    arm_dir = data_dir / "MTMR_28002"
    if not arm_dir.is_dir():
        pytest.skip(f"{arm_dir} not found")
    with pytest.warns(UserWarning):
        arm = load_arm_dir(arm_dir)
    r = tf.reproduction_report(sweeps, gc, tf.json_vector(gc), {"random/N319": arm.splits["random/N319"]})
    assert r["n_agree"] == 70 and r["max_rel_diff"] < 1e-9
    t = r["test"]["random/N319"]
    assert t["tool_json_avg_rrmse"] == pytest.approx(27.17, abs=0.01)
    assert abs(t["difference"]) < 1e-4
    # the float32 PTMParams of from_dvrk_json agree within 1e-6 relative
    r32 = tf.reproduction_report(sweeps, gc, mlse4pol.from_dvrk_json(folder / "gc-MTMR-28002.json"))
    assert r32["n_agree"] == 70 and r32["max_rel_diff"] < 1e-6
