"""The dVRK json export that cannot lose to the tool's json: the weighted fit towards a reference
(fit_towards), the choice on selection rows (choose_export) and the largest difference between
two jsons over the travel (max_difference). Synthetic MTM-like data only, no real files."""
import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.sampling import make_limits, sample_q, sample_u
from pkd_jax.core.types import Samples
from pkd_jax.deploy import console as con
from pkd_jax.deploy.dvrk_json import fit_error, fit_mlse4pol, write_dvrk_json
from pkd_jax.deploy.export_choice import choose_export, departure, fall_back_outside, fit_towards, max_difference, safe_limits
from pkd_jax.teacher.mlse4pol import PTMParams, design_matrix, from_dvrk_json, gravity_regressor, identify

# MTML_34863's dataCollection_config_customized.json (degrees)
LIM = make_limits([-9, -14, -34, -190, -85, -40], [18, 9, 34, 80, 175, 40], (1, 2), -11, 9)
TEMPLATE_DEGREES = (4, 1, 4, 4, 4, 4)
N_POSES = 500           # model poses (x 2 directions = N_TRAIN rows): few distinct shapes, few eager compiles
N_TRAIN = N_SELECT = 2 * N_POSES
NOISE = 0.05            # measurement noise, a fraction of each joint's RMS torque
GRID = {"lams": (1e-6, 1e-4, 1e-2, 1.0, 1e2), "mixes": (0.0, 0.5, 1.0), "template_degrees": TEMPLATE_DEGREES,
        "n_poses": N_POSES}

# An MTM-like truth (float32-representable, so the tool's json holds it exactly): joint RMS torques
# about 0.03 / 0.31 / 0.29 / 0.05 / 0.014 / 0.012 N m, joint 2 a 1POL joint.
TRUTH = PTMParams(*(np.asarray(a, np.float32).astype(np.float64) for a in (
    [-0.30, 0.03, 0.024, 0.008, 0.0017, -0.02, -0.009, -0.0017, 0.0044, -0.0002],
    [[-0.02, 0.22, -0.36, 0.37, -0.08], [-0.2, 3.0, 0, 0, 0], [0.056, 0.11, 0.09, -0.12, -0.06],
     [0.03, 0.03, 0.026, 0.001, -0.0018], [0.054, -0.085, -0.024, 0.0175, -0.0012],
     [0.0013, -0.0013, -0.0045, -0.0024, 0.0167]],
    [[-0.047, 0.10, 0.067, -0.23, 0.29], [-0.21, 3.1, 0, 0, 0], [0.036, 0.088, 0.043, 0.03, 0.028],
     [-0.054, 0.021, 0.029, 0.009, 0.0003], [0.042, -0.081, -0.024, 0.0163, -0.0009],
     [-0.0001, -0.0005, 0.006, 0.0015, -0.0295]])))


def vec(theta):
    return np.concatenate([np.asarray(t, np.float64).reshape(-1) for t in theta])


def eq20(theta, q, u):
    """eq. 20 in float64 through the library's regressor rows."""
    q = np.asarray(q, np.float64)
    return (design_matrix(q, u) @ vec(theta)).reshape(q.shape)


def rrmse(theta, s):
    w = np.broadcast_to(np.asarray(s.mask, np.float64).reshape(len(s.q), -1), s.q.shape)
    tau = np.where(w > 0, s.tau, 0.0)
    err = np.where(w > 0, eq20(theta, s.q, s.u) - tau, 0.0)
    return np.sqrt((w * err ** 2).sum(0) / (w * tau ** 2).sum(0))


def measured(theta, n, seed, noise=NOISE, extra=None):
    """Rows of a PTM's torques (+ ``extra(q)``) with Gaussian noise of ``noise`` x each joint's RMS."""
    kq, ku = jax.random.split(jax.random.PRNGKey(100 + seed))
    q = np.asarray(sample_q(kq, n, LIM), np.float64)
    u = np.asarray(sample_u(ku, n, 6), np.float64)
    tau = eq20(theta, q, u) + (0 if extra is None else extra(q))
    rms = np.sqrt((tau ** 2).mean(0))
    tau = tau + np.random.default_rng(seed).normal(size=tau.shape) * noise * rms
    return Samples(q, u, tau, np.ones(n))


def perturbed(theta, seed, scale=0.05, joints=range(6), gravity=0.05):
    """theta with each polynomial coefficient of ``joints`` off by ``scale`` of itself (N(0, 1)
    factors), theta_g by ``gravity`` of itself: a json ~20 % avg RRMSE off, like the tool's."""
    r = np.random.default_rng(seed)
    g, tp, tn = (np.array(t) for t in theta)
    g = g * (1 + gravity * r.normal(size=g.shape))
    for j in joints:
        tp[j] = tp[j] * (1 + scale * r.normal(size=5))
        tn[j] = tn[j] * (1 + scale * r.normal(size=5))
    return PTMParams(*(np.asarray(a, np.float32).astype(np.float64) for a in (g, tp, tn)))


def model_of(theta, extra=None):
    """model_both of a PTM (+ an ``extra(q)`` torque in both directions), float64 on the host."""
    def both(q):
        qq = np.asarray(q, np.float64)
        tp, tn = eq20(theta, qq, np.ones(qq.shape)), eq20(theta, qq, np.zeros(qq.shape))
        e = 0 if extra is None else extra(qq)
        return tp + e, tn + e
    return both


def model_block(both, share=1.0, seed=0):
    q = np.asarray(sample_q(jax.random.PRNGKey(seed), N_POSES, LIM), np.float64)
    tp, tn = both(q)
    return (np.concatenate([q, q]), np.concatenate([np.ones(q.shape), np.zeros(q.shape)]),
            np.concatenate([tp, tn]), np.ones(2 * N_POSES), share)


def cross_joint(q, a=0.004):
    """A torque on joint 2 only, shaped like a gravity column that also loads joints 3-5
    (g dpsi_7/dq_2): eq. 20 cannot follow it without spoiling the small joints."""
    with jax.enable_x64(True):
        col = np.asarray(gravity_regressor(jnp.asarray(q, jnp.float64)))[:, 1, 6]
    out = np.zeros(q.shape)
    out[:, 1] = a * col
    return out


def rms_of(s):
    return np.sqrt((s.tau ** 2).mean(0))


# ------------------------------------------------------------------------------- fit_towards
def test_lam_inf_is_the_reference_and_lam_pulls_between():
    ref = PTMParams(*(jnp.asarray(t, jnp.float32) for t in perturbed(TRUTH, 1)))
    train = measured(TRUTH, N_TRAIN, 0)
    targets = [(train.q, train.u, train.tau, train.mask, 1.0)]
    out = fit_towards(ref, targets, rms_of(train), np.inf)
    for a, b in zip(out, ref):
        assert a.dtype == np.float64
        np.testing.assert_array_equal(a, np.asarray(b, np.float64))
    # a lowered order zeroes the reference's higher coefficients rather than keeping them
    low = fit_towards(ref, targets, rms_of(train), np.inf, degrees=(1, 1, 4, 4, 4, 4))
    assert np.all(low.theta_pos[0, 2:] == 0) and np.all(low.theta_neg[0, 2:] == 0)
    np.testing.assert_array_equal(low.theta_pos[2:], np.asarray(ref.theta_pos[2:], np.float64))
    # finite lam moves from the reference (lam large) to the data (lam small): the data term
    # (mean over joints of RRMSE^2 on the rows, rms from the same rows) falls as lam falls
    fits = [fit_towards(ref, targets, rms_of(train), lam) for lam in (1e6, 1.0, 1e-2, 1e-6)]
    moved = [np.abs(eq20(f, train.q, train.u) - eq20(ref, train.q, train.u)).max() for f in fits]
    assert moved[0] < 1e-4 * moved[-1]
    data = [float((rrmse(f, train) ** 2).mean()) for f in fits]
    assert all(a > b for a, b in itertools.pairwise(data))


def test_weighted_fit_beats_unweighted_on_small_joints():
    """The N m fit trades joint 5's whole torque for a few % of joint 2's; the 1 / rms^2 fit does not."""
    both = model_of(TRUTH, cross_joint)
    unweighted = fit_mlse4pol(both, LIM, n_poses=N_POSES, degrees=TEMPLATE_DEGREES)
    block = model_block(both)
    rms = np.sqrt((block[2] ** 2).mean(0))
    weighted = fit_towards(TRUTH, [block], rms, 1e-8, degrees=TEMPLATE_DEGREES)
    err_u, err_w = (fit_error(t, both, LIM, n_poses=N_POSES) for t in (unweighted, weighted))
    j5_u = (err_u["rrmse_pos_percent"][4] + err_u["rrmse_neg_percent"][4]) / 2
    j5_w = (err_w["rrmse_pos_percent"][4] + err_w["rrmse_neg_percent"][4]) / 2
    assert j5_w < 0.5 * j5_u and j5_u > 5
    assert err_w["avg_rrmse_percent"] < err_u["avg_rrmse_percent"]


def test_lam_zero_on_model_targets_is_plain_least_squares():
    """Equivalence: unit rms, lam -> 0, model targets only = identify's least squares (tiny ridge),
    whatever the reference; on a model eq. 20 cannot represent, so the fit is not the truth."""
    block = model_block(model_of(TRUTH, cross_joint))
    plain = identify(block[0], block[1], block[2], None, TEMPLATE_DEGREES, ridge=1e-12)
    check = measured(TRUTH, N_SELECT, 5, noise=0.0)
    fits = [fit_towards(ref, [block], np.ones(6), lam, degrees=TEMPLATE_DEGREES)
            for ref, lam in ((TRUTH, 0.0), (perturbed(TRUTH, 3, scale=2.0, gravity=1.0), 0.0), (TRUTH, 1e-12))]
    p_plain = eq20(plain, check.q, check.u)
    for f in fits:
        np.testing.assert_allclose(eq20(f, check.q, check.u), p_plain, rtol=0, atol=2e-5)   # identify is float32
    np.testing.assert_allclose(eq20(fits[1], check.q, check.u), eq20(fits[0], check.q, check.u), rtol=0, atol=1e-9)
    assert np.abs(eq20(fits[0], check.q, check.u) - eq20(TRUTH, check.q, check.u))[:, 1].max() > 1e-3


def test_masked_joint_cannot_move_the_fit():
    ref = perturbed(TRUTH, 4)
    train = measured(TRUTH, N_TRAIN, 1)
    rms = rms_of(train)
    w = np.ones((N_TRAIN, 6))
    w[:, 2] = 0.0               # joint 3 unmeasured
    w[:20] = 0.0                # padding rows
    tau = train.tau.copy()
    tau[:20] = np.nan
    fit = fit_towards(ref, [(train.q, train.u, tau, w, 1.0)], rms, 1e-3)
    scrambled = tau.copy()
    scrambled[:, 2] = np.random.default_rng(9).permutation(tau[:, 2]) * 10 + 3
    again = fit_towards(ref, [(train.q, train.u, scrambled, w, 1.0)], rms, 1e-3)
    for a, b in zip(fit, again):
        np.testing.assert_array_equal(a, b)
    # joint 3's polynomials are seen by no weighted row: they stay the reference's
    np.testing.assert_array_equal(fit.theta_pos[2], ref.theta_pos[2])
    np.testing.assert_array_equal(fit.theta_neg[2], ref.theta_neg[2])
    assert np.abs(fit.theta_pos[3] - ref.theta_pos[3]).max() > 1e-4
    # a row mask (N,): the padding rows (NaN torques) are left out, as if never passed
    rows = fit_towards(ref, [(train.q, train.u, tau, w[:, 0], 1.0)], rms, 1e-3)
    kept = fit_towards(ref, [(train.q[20:], train.u[20:], tau[20:], np.ones(N_TRAIN - 20), 1.0)], rms, 1e-3)
    np.testing.assert_allclose(vec(rows), vec(kept), rtol=1e-9, atol=1e-12)


def test_float64_out():
    train = measured(TRUTH, N_TRAIN, 2)
    fit = fit_towards(PTMParams(*(jnp.asarray(t, jnp.float32) for t in TRUTH)),
                      [(train.q, train.u, train.tau, train.mask, 1.0)], rms_of(train), 1e-2)
    x = vec(fit)
    assert all(isinstance(t, np.ndarray) and t.dtype == np.float64 for t in fit)
    assert np.mean(x != x.astype(np.float32).astype(np.float64)) > 0.5


def test_fit_towards_errors():
    train = measured(TRUTH, N_TRAIN, 2)
    ok = [(train.q, train.u, train.tau, train.mask, 1.0)]
    with pytest.raises(ValueError, match="rms must be 6 finite numbers > 0"):
        fit_towards(TRUTH, ok, [1, 1, 0, 1, 1, 1], 1.0)
    with pytest.raises(ValueError, match="lam must be >= 0"):
        fit_towards(TRUTH, ok, np.ones(6), -1.0)
    with pytest.raises(ValueError, match=r"weights must have shape \(1000,\) or \(1000, 6\)"):
        fit_towards(TRUTH, [(train.q, train.u, train.tau, np.ones((N_TRAIN, 5)), 1.0)], np.ones(6), 1.0)
    with pytest.raises(ValueError, match="no row of weight > 0"):
        fit_towards(TRUTH, [(train.q, train.u, train.tau, np.zeros(N_TRAIN), 1.0)], np.ones(6), 1.0)
    with pytest.raises(ValueError, match="degrees must be 6 integers"):
        fit_towards(TRUTH, ok, np.ones(6), 1.0, degrees=(4, 5, 4, 4, 4, 4))


# ----------------------------------------------------------------------------- choose_export
def test_optimal_tool_comes_back():
    """The tool's json already is the truth and every target is noise-free: nothing beats it."""
    tool = TRUTH
    train, select = measured(tool, N_TRAIN, 0, noise=0.0), measured(tool, N_SELECT, 1, noise=0.0)
    theta, rep = choose_export(tool, model_of(tool), train, select, LIM, **GRID)
    assert rep["tool"]["select_avg_rrmse"] < 1e-12
    # fits that equal the tool up to rounding (several score within 1e-12 of it) do not replace it
    assert sum(c["select_avg_rrmse"] < 1e-12 for c in rep["candidates"][1:]) >= 1
    assert rep["chosen"]["index"] == 0 and rep["fallback_joints"] == []
    assert rep["final"] == rep["tool"]
    for a, b in zip(theta, tool):
        np.testing.assert_array_equal(a, b)
    assert len(rep["candidates"]) == 1 + 5 * 3 * 2


def test_perturbed_tool_is_beaten_and_the_choice_generalises(tmp_path):
    """The tool is off, the model is the truth: the choice reaches the truth's selection score
    (the noise), and is also closer to the truth on fresh noise-free poses; the written json reads
    back with the same predictions (within float32: from_dvrk_json casts to float32)."""
    tool = perturbed(TRUTH, 7)
    train, select = measured(TRUTH, N_TRAIN, 2), measured(TRUTH, N_SELECT, 3)
    theta, rep = choose_export(tool, model_of(TRUTH), train, select, LIM, **GRID)
    truth_score = float(rrmse(TRUTH, select).mean())
    final, tool_score = rep["final"]["select_avg_rrmse"], rep["tool"]["select_avg_rrmse"]
    assert tool_score > 2 * truth_score
    assert final <= tool_score and abs(final - truth_score) < 0.1 * truth_score
    assert rep["chosen"]["index"] != 0
    np.testing.assert_allclose(rrmse(theta, select).mean(), final, rtol=1e-12)
    np.testing.assert_allclose(rep["rms_Nm"], rms_of(train), rtol=1e-12)
    fresh = measured(TRUTH, N_SELECT, 4, noise=0.0)
    assert rrmse(theta, fresh).mean() < 0.3 * rrmse(tool, fresh).mean()
    assert all(t.dtype == np.float64 for t in theta)

    tpl = tmp_path / "gc-MTML-99999.json"
    tpl.write_text(json.dumps({"GC_controller": {
        "gc_dynamic_params_pos": [float(x) for x in np.concatenate([tool.theta_g, tool.theta_pos.ravel()])],
        "gc_dynamic_params_neg": [float(x) for x in np.concatenate([tool.theta_g, tool.theta_neg.ravel()])]},
        "lse": {f"joint{j + 1}": {"fit_method": f"{d}POL"} for j, d in enumerate(TEMPLATE_DEGREES)}}, indent=4))
    out = write_dvrk_json(theta, tpl, tmp_path / "out.json", {"export": rep})
    d = json.loads(out.read_text())
    assert d["GC_controller"]["gc_dynamic_params_pos"] == list(np.concatenate([theta.theta_g, theta.theta_pos.ravel()]))
    back = from_dvrk_json(out)
    assert back.theta_g.dtype == jnp.float32
    q, u = fresh.q, fresh.u
    np.testing.assert_allclose(eq20(back, q, u), eq20(theta, q, u), rtol=0, atol=2e-6)
    assert d["pkd_jax"]["export"]["chosen"] == rep["chosen"]


def test_per_joint_fallback_keeps_the_tools_better_joint():
    """The model is wrong on joint 6 only (an offset of most of its torque), the tool right on joint 6
    and off on joints 1-5: a model-only fit takes joints 1-5 from the model, and joint 6's
    polynomials go back to the tool's; selection rows with a per-joint mask."""
    def offset6(q):
        e = np.zeros(q.shape)
        e[:, 5] = 0.01
        return e
    tool = perturbed(TRUTH, 11, joints=range(5), gravity=0.0)
    train, select = measured(TRUTH, N_TRAIN, 5), measured(TRUTH, N_SELECT, 6)
    mask = np.ones((N_SELECT, 6))
    mask[::3, 0] = 0.0
    tau = select.tau.copy()
    tau[::3, 0] = np.nan
    select = Samples(select.q, select.u, tau, mask)
    theta, rep = choose_export(tool, model_of(TRUTH, offset6), train, select, LIM,
                               **{**GRID, "mixes": (0.0,), "lams": (1e-4, 1e-3, 1e-2)})
    assert rep["fallback_joints"] == [6]
    winner = rep["candidates"][rep["chosen"]["index"]]
    assert winner["select_rrmse"][5] > 3 * rep["tool"]["select_rrmse"][5]
    np.testing.assert_allclose(rep["final"]["select_rrmse"][5], rep["tool"]["select_rrmse"][5], rtol=0.05)
    assert rep["final"]["select_avg_rrmse"] < winner["select_avg_rrmse"] < rep["tool"]["select_avg_rrmse"]
    np.testing.assert_array_equal(theta.theta_pos[5], tool.theta_pos[5])
    np.testing.assert_allclose(rrmse(theta, select), rep["final"]["select_rrmse"], rtol=1e-12)


def test_a_bad_model_cannot_make_the_export_worse_than_the_tool():
    """The model is far off and only its torques are fitted: most fits lose to the tool's json
    on the selection rows, the export does not."""
    tool = perturbed(TRUTH, 7)
    train, select = measured(TRUTH, N_TRAIN, 2), measured(TRUTH, N_SELECT, 3)
    theta, rep = choose_export(tool, model_of(perturbed(TRUTH, 8, scale=0.5, gravity=0.3)), train, select, LIM,
                               **{**GRID, "mixes": (0.0,)})
    tool_score = rep["tool"]["select_avg_rrmse"]
    worse = [c["select_avg_rrmse"] > tool_score for c in rep["candidates"][1:]]
    assert np.mean(worse) > 0.5
    assert rep["final"]["select_avg_rrmse"] <= tool_score
    np.testing.assert_allclose(rrmse(theta, select).mean(), rep["final"]["select_avg_rrmse"], rtol=1e-12)


def test_choose_export_errors():
    train, select = measured(TRUTH, N_TRAIN, 0), measured(TRUTH, N_SELECT, 1)
    with pytest.raises(ValueError, match="mixes must be"):
        choose_export(TRUTH, model_of(TRUTH), train, select, LIM, **{**GRID, "mixes": (1.5,)})
    with pytest.raises(ValueError, match="joint 3 has no training row"):
        m = np.ones((N_TRAIN, 6))
        m[:, 2] = 0
        choose_export(TRUTH, model_of(TRUTH), train._replace(mask=m), select, LIM, **GRID)
    with pytest.raises(ValueError, match="6 joints, the limits have 3"):
        choose_export(TRUTH, model_of(TRUTH), train, select, make_limits([-1] * 3, [1] * 3), **GRID)


# ------------------------------------------------------------------- choose_export for the console
CONSOLE_GC = {"db_vel_vec": [0.02] * 7, "sat_vec_vec": [0.2] * 7, "fric_comp_ratio_vec": [1.0] * 7,
              "safe_lower_torque_limit": [-100.0] * 7, "safe_upper_torque_limit": [100.0] * 7}


def halved_direction_part(theta):
    """theta with the half-difference of its polynomials (eq. 21's tau_d) halved, their mean kept."""
    tp, tn = (np.asarray(t, np.float64) for t in (theta.theta_pos, theta.theta_neg))
    c, d = 0.5 * (tp + tn), 0.5 * (tp - tn)
    return PTMParams(np.asarray(theta.theta_g, np.float64), c + 0.5 * d, c - 0.5 * d)


def test_a_candidate_that_wins_eq20_but_loses_at_rest_is_not_admissible():
    """The tool's json has the right mean of the two directions but half their difference; the
    model the right difference but its mean off by a constant (0.3 of the RMS half-difference per
    joint). Every fit towards the model improves eq. 20 on the selection rows (the difference
    counts more there) and worsens the console at rest (its mean only): on eq. 20 alone a fit wins,
    on the console's three scores the tool's json stays."""
    select = measured(TRUTH, N_SELECT, 21, noise=0.0)
    train = measured(TRUTH, N_TRAIN, 20, noise=0.0)
    tool = halved_direction_part(TRUTH)
    tp, tn = eq20(TRUTH, select.q, np.ones(select.q.shape)), eq20(TRUTH, select.q, np.zeros(select.q.shape))
    offset = 0.3 * np.sqrt((((tp - tn) / 2) ** 2).mean(0))
    model = model_of(TRUTH, lambda q: np.broadcast_to(offset, q.shape))
    grid = {**GRID, "mixes": (0.0,)}
    plain, rep_plain = choose_export(tool, model, train, select, LIM, **grid)
    assert rep_plain["chosen"]["index"] != 0
    assert rep_plain["final"]["select_avg_rrmse"] < rep_plain["tool"]["select_avg_rrmse"]
    c = con.make_console(tool, {"version": 2, "GC_controller": CONSOLE_GC})
    theta, rep = choose_export(tool, model, train, select, LIM, **grid, console=c)
    cands = rep["candidates"]
    wins_eq20 = [e for e in cands[1:] if e["select_console"]["eq20"]["avg"] < cands[0]["select_console"]["eq20"]["avg"]]
    assert wins_eq20 and all(e["select_console"]["rest"]["avg"] > cands[0]["select_console"]["rest"]["avg"]
                             for e in wins_eq20)
    assert not any(e["admissible"] for e in wins_eq20)
    assert {e["targets"] for e in cands[1:]} == {"eq20", "console"}
    assert rep["chosen"]["index"] == 0
    for a, b in zip(theta, tool):
        np.testing.assert_array_equal(a, b)
    # the console's eq20 mode with ratio 1 and wide limits is eq. 20: the same scores as without it
    np.testing.assert_allclose(cands[0]["select_console"]["eq20"]["avg"], rep_plain["tool"]["select_avg_rrmse"],
                               rtol=1e-12)


def test_an_admissible_console_fit_is_chosen_when_the_model_is_right():
    """The model is the truth, the tool's json has half its direction part: a fit beats the tool
    in all three modes and is chosen."""
    select, train = measured(TRUTH, N_SELECT, 23, noise=0.0), measured(TRUTH, N_TRAIN, 22, noise=0.0)
    tool = halved_direction_part(TRUTH)
    c = con.make_console(tool, {"version": 2, "GC_controller": CONSOLE_GC})
    theta, rep = choose_export(tool, model_of(TRUTH), train, select, LIM, **{**GRID, "mixes": (0.0,)}, console=c)
    assert rep["chosen"]["index"] != 0
    fin, tl = rep["final"]["select_console"], rep["tool"]["select_console"]
    assert all(fin[m]["avg"] <= tl[m]["avg"] for m in con.MODES)
    assert fin["eq20"]["avg"] < 0.2 * tl["eq20"]["avg"]


def test_fewer_than_40_selection_rows_keep_the_tools_json():
    train = measured(TRUTH, N_TRAIN, 24)
    tool = perturbed(TRUTH, 7)
    full = measured(TRUTH, 60, 25)
    few = Samples(full.q, full.u, full.tau, np.r_[np.ones(39), np.zeros(21)])
    theta, rep = choose_export(tool, model_of(TRUTH), train, few, LIM, **GRID)
    assert rep["n_select_rows"] == 39 and "fewer than 40" in rep["note"] and rep["chosen"]["index"] == 0
    for a, b in zip(theta, tool):
        np.testing.assert_array_equal(a, b)
    enough = Samples(full.q, full.u, full.tau, np.r_[np.ones(40), np.zeros(20)])
    _, rep40 = choose_export(tool, model_of(TRUTH), train, enough, LIM, **GRID)
    assert rep40["n_select_rows"] == 40 and "note" not in rep40 and rep40["chosen"]["index"] != 0


def test_safe_limits_by_the_tools_rule_never_narrower():
    q = np.zeros((3, 6))
    tau = np.array([[0.5, -0.2, 0.1, 0.0, 0.0, 9.0], [-0.4, 0.3, 0.2, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    mask = np.ones((3, 6))
    mask[2, 0] = 0.0      # a masked entry does not count
    mask[0, 5] = 0.0
    lo, hi = safe_limits(Samples(q, q, tau, mask), [-0.1] * 6, [0.25] * 6)
    np.testing.assert_allclose(lo, [-0.4, -0.2, -0.1, -0.1, -0.1, -0.1])
    np.testing.assert_allclose(hi, [0.5, 0.3, 0.25, 0.25, 0.25, 0.25])


def test_write_dvrk_json_edits_the_safe_limits(tmp_path):
    tpl = tmp_path / "gc-MTML-99999.json"
    text = json.dumps({"version": "2.0", "GC_controller": {
        **{f: CONSOLE_GC[f] for f in con.V2_FIELDS},
        "gc_dynamic_params_pos": [float(x) for x in np.concatenate([TRUTH.theta_g, TRUTH.theta_pos.ravel()])],
        "gc_dynamic_params_neg": [float(x) for x in np.concatenate([TRUTH.theta_g, TRUTH.theta_neg.ravel()])],
        "safe_upper_torque_limit": [0.1, 0.7, 0.5, 0.2, 0.05, 0.04, 0],
        "safe_lower_torque_limit": [-0.1, 0.3, 0.1, -0.2, -0.05, -0.04, -9e-05]}}, indent=4)
    tpl.write_text(text)
    lo, hi = np.array([-0.2, 0.2, 0.0, -0.3, -0.06, -0.05]), np.array([0.2, 0.8, 0.6, 0.3, 0.06, 0.05])
    d = json.loads(write_dvrk_json(TRUTH, tpl, tmp_path / "out.json", {}, limits=(lo, hi)).read_text())
    assert d["GC_controller"]["safe_lower_torque_limit"] == [*lo.tolist(), -9e-05]
    assert d["GC_controller"]["safe_upper_torque_limit"] == [*hi.tolist(), 0]
    assert d["version"] == "2.0"
    c = con.make_console(TRUTH, d)
    np.testing.assert_array_equal(c.lower, lo)
    with pytest.raises(ValueError, match="lower limits above"):
        write_dvrk_json(TRUTH, tpl, tmp_path / "bad.json", {}, limits=(hi, lo))


def test_a_joint_departing_outside_the_box_falls_back_to_the_tools_polynomials():
    q = np.asarray(sample_q(jax.random.PRNGKey(5), 200, LIM), np.float64)
    tp = np.array(TRUTH.theta_pos)
    tn = np.array(TRUTH.theta_neg)
    tp[3, 4] += 0.1       # joint 4's q^4 term: 0.1 N m at 1 rad
    tn[0, 0] += 0.01      # joint 1: a constant 0.01 N m
    theta = TRUTH._replace(theta_pos=tp, theta_neg=tn)
    d = departure(theta, TRUTH, q)
    np.testing.assert_allclose(d[0], 0.01, rtol=1e-9)
    np.testing.assert_allclose(d[3], 0.1 * (q[:, 3] ** 4).max(), rtol=1e-9)
    assert np.all(d[[1, 2, 4, 5]] < 1e-12)
    band = np.full(6, 0.1)     # half the band 0.05: joint 4 departs by more, joint 1 by less
    out, rep = fall_back_outside(theta, TRUTH, q, band)
    assert rep["fallback_joints"] == [4]
    np.testing.assert_array_equal(out.theta_pos[3], TRUTH.theta_pos[3])
    np.testing.assert_array_equal(out.theta_neg[0], tn[0])
    np.testing.assert_allclose(rep["after_max_abs_Nm"][0], 0.01, rtol=1e-4)
    assert rep["after_max_abs_Nm"][3] < 1e-9


# ---------------------------------------------------------------------------- max_difference
def test_max_difference_known_values():
    assert max_difference(TRUTH, TRUTH, LIM, n_poses=N_POSES)["max_abs_Nm"] == [0.0] * 6
    tp, tn = np.array(TRUTH.theta_pos), np.array(TRUTH.theta_neg)
    tp[5, 0] += 0.01                  # a constant on joint 6 after positive motion
    tn[3, 1] += 0.001                 # a slope on joint 4 after negative motion
    d = max_difference(TRUTH._replace(theta_pos=tp, theta_neg=tn), TRUTH, LIM, n_poses=N_POSES)
    np.testing.assert_allclose(d["max_abs_pos_Nm"], [0, 0, 0, 0, 0, 0.01], rtol=0, atol=1e-15)
    far = 0.001 * np.radians(190)     # |q4| reaches 190 deg
    assert d["max_abs_neg_Nm"][:3] == [0.0] * 3 and 0.97 * far < d["max_abs_neg_Nm"][3] <= far
    assert d["max_abs_Nm"][3] == d["max_abs_neg_Nm"][3] and d["at_q_deg"][3][3] < -180
