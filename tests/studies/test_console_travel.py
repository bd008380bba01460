"""Where the dVRK console uses an exported json: the MTM's own travel with its joint 2 + 3
coupling (real_arm.console_limits), and the rows outside a recorded box (real_arm.outside_box)."""
import numpy as np
import pytest

from pkd_jax.arms.mtm import MTM_COUPLING_DEG, MTM_LOWER_DEG, MTM_UPPER_DEG
from pkd_jax.core.sampling import make_limits
from pkd_jax.recordings.dfnn4gcc import ArmData
from pkd_jax.studies.real_arm import console_limits, outside_box

# MTML_34863's dataCollection_config_customized.json (degrees): its box keeps q2 + q3 <= 9 deg
BOX = make_limits([-9, -14, -34, -190, -85, -40], [18, 9, 34, 80, 175, 40], (1, 2), -11, 9, degrees=True)


def arm(name, limits=BOX):
    return ArmData(name, {}, limits, "test", None, None)


def test_console_limits_are_the_mtms_travel_and_coupling_mirrored_for_an_mtml():
    t = console_limits(arm("MTML_34863"))
    # MTMR -40..40, -14..45, -34..34, -80..190, -85..175, -40..40; an MTML mirrors joints 1, 4, 6
    np.testing.assert_allclose(np.degrees(t.lower), [-40, -14, -34, -190, -85, -40])
    np.testing.assert_allclose(np.degrees(t.upper), [40, 45, 34, 80, 175, 40])
    assert t.coupling == (1, 2)
    np.testing.assert_allclose(np.degrees([t.coupling_lower, t.coupling_upper]), MTM_COUPLING_DEG)
    small = make_limits([-5] * 6, [5] * 6, (1, 2), -5, 5, degrees=True)
    r = console_limits(arm("MTMR_28002", small))
    np.testing.assert_allclose(np.degrees(r.lower), MTM_LOWER_DEG)
    np.testing.assert_allclose(np.degrees(r.upper), MTM_UPPER_DEG)


def test_console_limits_widen_to_a_box_that_reaches_further():
    wide = make_limits([-50, -20, -34, -80, -85, -40], [40, 45, 34, 190, 175, 60], (1, 2), -30, 50, degrees=True)
    t = console_limits(arm("MTMR_1", wide))
    np.testing.assert_allclose(np.degrees(t.lower), [-50, -20, -34, -80, -85, -40])
    np.testing.assert_allclose(np.degrees(t.upper), [40, 45, 34, 190, 175, 60])
    np.testing.assert_allclose(np.degrees([t.coupling_lower, t.coupling_upper]), [-30, 50])


def test_outside_box_counts_the_coupling():
    d = np.radians
    inside = d([0, 5, 3, 0, 0, 0])                 # q2 + q3 = 8 deg
    coupled = d([0, 6, 5, 0, 0, 0])                # each joint inside its range, q2 + q3 = 11 > 9 deg
    joint = d([20, 0, 0, 0, 0, 0])                 # joint 1 above 18 deg
    low = d([0, -10, -5, 0, 0, 0])                 # q2 + q3 = -15 < -11 deg
    np.testing.assert_array_equal(outside_box(BOX, np.stack([inside, coupled, joint, low])), [False, True, True, True])
    travel = console_limits(arm("MTML_34863"))
    # the box's coupled pose is inside the console's travel (q2 + q3 <= 41 deg), the box's edge too
    np.testing.assert_array_equal(outside_box(travel, np.stack([inside, coupled, d([0, 9, 34, 0, 0, 0])])),
                                  [False, False, True])


def test_console_scores_of_known_cases():
    """The tool's json scored against itself: differences 0; with ratio 1 and wide limits the
    eq20 and moving modes are eq. 20's RRMSE; at rest the mean of the two directions; a json whose
    limits cut every joint clamps every entry."""
    from pkd_jax.core.metrics import rrmse
    from pkd_jax.core.types import Samples
    from pkd_jax.deploy import console as con
    from pkd_jax.studies.real_arm import console_scores
    from pkd_jax.teacher.mlse4pol import PTMParams

    r = np.random.default_rng(0)
    theta = PTMParams(r.normal(0, 0.02, 10), r.normal(0, 0.05, (6, 5)), r.normal(0, 0.05, (6, 5)))
    gc = {"db_vel_vec": [0.02] * 7, "sat_vec_vec": [0.2] * 7, "fric_comp_ratio_vec": [1.0] * 7,
          "safe_lower_torque_limit": [-50.0] * 7, "safe_upper_torque_limit": [50.0] * 7}
    tool = con.make_console(theta, {"version": 2, "GC_controller": gc})
    q = r.uniform(-0.5, 0.5, (50, 6))
    u = (r.random((50, 6)) > 0.5).astype(float)
    tp, tn = con.directions(tool, q)
    tau = u * tp + (1 - u) * tn + r.normal(0, 0.05, q.shape)
    s = Samples(*(a.astype(np.float32) for a in (q, u, tau, np.ones(50))))
    res = console_scores(s, tool, tool, (tp, tn), draws=200)
    want = lambda p: 100 * float(np.mean(np.asarray(rrmse(p.astype(np.float32), s.tau, s.mask))))  # noqa: E731
    assert res["eq20"]["dvrk_tool_json"] == pytest.approx(want(u * tp + (1 - u) * tn), abs=1e-3)
    assert res["moving"]["dvrk_tool_json"] == pytest.approx(res["eq20"]["dvrk_tool_json"], abs=1e-9)
    assert res["rest"]["dvrk_tool_json"] == pytest.approx(want((tp + tn) / 2), abs=1e-3)
    for mode in con.MODES:
        assert res[mode]["exported - tool"]["value"] == 0 and res[mode]["selected - tool"]["value"] == 0
        assert res[mode]["clamped_fraction"]["dvrk_tool_json"] == [0.0] * 6
    tight = tool._replace(lower=np.full(6, 1e3), upper=np.full(6, 2e3))   # every output below the lower limit
    res = console_scores(s, tool, tight, (tp, tn), draws=200)
    assert res["rest"]["clamped_fraction"]["exported_json"] == [1.0] * 6
    assert res["measured_outside_limits"]["exported_json"] == [1.0] * 6
