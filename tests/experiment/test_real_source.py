"""One preparation of a real arm's folder for every study on it: the real-arm study's rows and the
pose study's pool are the same arrays, the roles split the validation recording into its even and
odd rows, and a flagged test split is also given without its flagged rows."""
import numpy as np
import pytest

from pkd_jax.experiment.real_source import prepare_arm
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.recordings.quality import Flag
from pkd_jax.studies import pose_efficiency, real_arm
from pkd_jax.teacher.mlse4pol import from_dvrk_json


def _same(a, b):
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a, b))


@pytest.fixture(scope="module")
def arm(data_dir):
    return load_arm_dir(data_dir / "MTML_41878")


def test_the_real_arm_study_and_the_pose_pool_read_the_arms_own_rows(arm):
    """On a clean arm both studies train on the recorded grid itself, test on the recorded test
    splits unedited, and teach with the arm's json."""
    st = real_arm.prepare(arm, real_arm.RealConfig.quick())
    pool = pose_efficiency.real_source(arm)
    for train in (st.train, pool.grid):
        assert _same(train, arm.splits["uniform/N4"])
    for tests in (st.tests, pool.tests):
        assert set(tests) == {"N40", "N400"} and all(_same(tests[k], arm.splits[f"random/{k}"]) for k in tests)
    want = from_dvrk_json(arm.gc_json)
    assert _same(st.theta, want) and _same(pool.theta, want)


def test_roles_are_the_validation_recordings_even_and_odd_rows(arm):
    src = prepare_arm(arm)
    v = arm.splits[src.valid_name]
    assert _same(src.valid[:3], v[:3]) and _same(src.select[:3], v[:3])   # the recording's shape kept
    rows = lambda s: np.asarray(s.mask).reshape(len(s.q), -1).any(1)  # noqa: E731
    n = len(v.q)
    assert (np.nonzero(rows(src.valid))[0] == np.arange(0, n, 2)).all()
    assert (np.nonzero(rows(src.select))[0] == np.arange(1, n, 2)).all()
    assert src.train_name == "uniform/N4" and set(src.tests) == {"N40", "N400"}


def test_a_flagged_test_split_is_also_given_without_its_flagged_rows(arm, monkeypatch):
    import pkd_jax.experiment.real_source as rs
    real_check = rs.check_arm

    def planted(a):   # one implausible row on N400, as check_arm would report it
        q = real_check(a)
        return q._replace(flags=q.flags + (Flag("random/N400", (), 2, "outlier", (7,), (9.9,), "planted"),))
    monkeypatch.setattr(rs, "check_arm", planted)
    src = prepare_arm(arm)
    assert set(src.tests) == {"N40", "N400", "N400-unflagged"}
    assert _same(src.tests["N400"], arm.splits["random/N400"])                     # the test split itself unedited
    m = np.asarray(src.tests["N400-unflagged"].mask)
    assert (m.reshape(len(m), -1)[7] == 0).all() and m.sum() < np.asarray(src.tests["N400"].mask).sum()
