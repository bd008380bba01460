import json

import numpy as np
import pytest
import scipy.io as sio

from pkd_jax.core.encoding import encode
from pkd_jax.recordings.dfnn4gcc import load_arm_dir, load_drift_points
from pkd_jax.recordings.splits import pick_splits
from synthetic_arm import TRAIN, write_arm


def test_loads_an_arm_with_unwrapped_angles(data_dir):
    a = load_arm_dir(data_dir / "MTML_34863")
    assert a.limits_source == "dataCollection_config_customized.json"
    assert {k: v.q.shape[0] for k, v in a.splits.items()} == {
        "uniform/N4": 8192, "random/N160": 160, "random/N40": 40, "random/N400": 400}
    tr = a.splits["uniform/N4"]
    # joint 4 of the MTML goes below -180 deg: atan2 alone would put those at +170..180
    assert np.degrees(float(tr.q[:, 3].min())) < -180
    raw = sio.loadmat(str(data_dir / "MTML_34863" / TRAIN))["input_mat"]
    np.testing.assert_allclose(encode(tr.q, (True,) * 6), raw[:, :12], atol=1e-6)
    np.testing.assert_array_equal(tr.u, raw[:, 12:])
    assert a.gc_json.name == "gc-MTML-34863.json" and "db_vel_vec" in a.gc_controller


def test_loads_the_older_mtmr_layout_and_infers_limits(data_dir):
    with pytest.warns(UserWarning, match="limits read off the data"):
        a = load_arm_dir(data_dir / "MTMR_28002")
    assert a.splits["uniform/N4"].q.shape == (8192, 6)
    assert set(a.splits) == {"uniform/N4", "random/N10", "random/N319"}
    assert a.gc_json is None
    # MTMR joint 4 range is -80..190 deg
    assert np.degrees(float(a.splits["uniform/N4"].q[:, 3].max())) > 180
    ready, q = load_drift_points(data_dir / "MTMR_28002")
    assert ready.shape == q.shape and q.shape[1] == 6


def _copy_arm(tmp_path):
    """A synthetic arm folder (tests/synthetic_arm.py): the error paths run without ../shared."""
    return write_arm(tmp_path)


def test_missing_split_is_named(tmp_path):
    arm = _copy_arm(tmp_path)
    (arm / TRAIN).unlink()
    with pytest.raises(FileNotFoundError, match="split 'uniform/N4' is missing"):
        load_arm_dir(arm)


def test_wrong_column_count_is_named(tmp_path):
    arm = _copy_arm(tmp_path)
    d = sio.loadmat(str(arm / TRAIN))
    sio.savemat(str(arm / TRAIN), {"input_mat": d["input_mat"][:, :17], "output_mat": d["output_mat"]})
    with pytest.raises(ValueError, match=r"D6_SinCosInput.mat: 'input_mat' must have 18 columns"):
        load_arm_dir(arm)


def test_nan_rows_are_named(tmp_path):
    arm = _copy_arm(tmp_path)
    d = sio.loadmat(str(arm / TRAIN))
    y = d["output_mat"].copy()
    y[5, 2] = np.nan
    y[9, 0] = np.inf
    sio.savemat(str(arm / TRAIN), {"input_mat": d["input_mat"], "output_mat": y})
    with pytest.raises(ValueError, match=r"2 rows contain NaN or inf \(first: row 5\)"):
        load_arm_dir(arm)


def test_angles_outside_the_limits_are_named(tmp_path):
    arm = _copy_arm(tmp_path)
    cfgp = arm / "real/dataCollection_config_customized.json"
    cfg = json.loads(cfgp.read_text())
    cfg["joint_pos_upper_limit"][0] = 0
    cfgp.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="outside the joint limits.*joint 1"):
        load_arm_dir(arm)


def test_not_an_arm_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="no 'real/' folder"):
        load_arm_dir(tmp_path)


def test_split_protocol_of_each_layout_is_pinned():
    """Which split validates and which test, for the current layout and the older MTMR one."""
    new = {k: None for k in ("uniform/N4", "random/N160", "random/N40", "random/N400")}
    old = {k: None for k in ("uniform/N4", "random/N10", "random/N319")}

    class _S:   # only the row count matters
        def __init__(self, n):
            self.q = np.zeros((n, 6))
    new = {k: _S(int(k.split("N")[-1])) for k in new}
    old = {k: _S(int(k.split("N")[-1])) for k in old}
    assert pick_splits(new) == ("random/N160", ["random/N40", "random/N400"])
    assert pick_splits(old) == ("random/N10", ["random/N319"])
    with pytest.raises(ValueError, match="need a validation and a test split"):
        pick_splits({"uniform/N4": _S(8), "random/N10": _S(10)})


def test_the_arms_own_tool_json_is_taken_over_a_distrusted_copy(tmp_path):
    """An arm folder may hold the tool's verdict copies beside its json (``gc-<ARM>-<SN>-notTrust.json``,
    which sorts first by name): the reader takes ``gc-<ARM>-<SN>.json``; with only a verdict copy
    left it takes that one and says which."""
    arm = write_arm(tmp_path, per_joint=2, sizes=(20, 10))
    real = arm / "real"
    plain = real / "gc-MTML-99999.json"
    distrusted = real / "gc-MTML-99999-notTrust.json"
    distrusted.write_text(plain.read_text())
    assert sorted(real.glob("gc-*.json"))[0] == distrusted
    assert load_arm_dir(arm).gc_json == plain
    plain.unlink()
    with pytest.warns(UserWarning, match="notTrust"):
        assert load_arm_dir(arm).gc_json == distrusted
