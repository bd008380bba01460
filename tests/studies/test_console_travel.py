"""Where the dVRK console uses an exported json: the MTM's own travel with its joint 2 + 3
coupling (real_arm.console_limits), and the rows outside a recorded box (real_arm.outside_box)."""
import numpy as np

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
