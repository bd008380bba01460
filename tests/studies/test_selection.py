"""The reported winner (``selected``) is chosen from selection-split scores alone: scrambling every
test torque changes the reported test numbers but never which candidate is selected."""
from __future__ import annotations

import copy

import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.arms import sim
from pkd_jax.experiment.results import select_on_valid
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.recordings.splits import pick_splits
from pkd_jax.studies import data_efficiency as simstudy
from pkd_jax.studies import real_arm as realstudy
from synthetic_arm import write_arm


def test_select_on_valid_takes_the_lowest_score_and_the_declared_order_breaks_ties():
    assert select_on_valid({"PTM": 3.0, "LfS": 2.0, "PKD": 2.5}) == ("LfS", 2.0)
    assert select_on_valid({"PKD": 1.0, "LfS": 1.0}) == ("PKD", 1.0)


def _scrambled_tests(arm, test_names):
    """The arm with every torque of its test splits replaced (random values of another scale)."""
    rng = np.random.default_rng(0)
    splits = dict(arm.splits)
    for k in test_names:
        s = splits[k]
        splits[k] = s._replace(tau=jnp.asarray(rng.uniform(-50, 50, np.shape(s.tau)), jnp.float32))
    return arm._replace(splits=splits)


def _selection_run(arm, tmp_path):
    rc = realstudy.RealConfig(seeds=2, T_p=200, max_epochs=4, ablation=False, beyond=True, chunk=None,
                              learners=("LfS", "PKD", "residual"), draws=200)
    st = realstudy.prepare(arm, rc)
    cells = realstudy.study_cells(st)
    done = {c.key: realstudy.train_cell(st, c.learner, c.spec, tmp_path) for c in cells}
    return st, realstudy.assemble(st, cells, done, out=tmp_path)


@pytest.mark.slow
def test_real_arm_selection_ignores_the_test_splits(tmp_path):
    """Every test-split torque scrambled before the study runs: the same selection (row and
    scores), other test numbers."""
    arm = load_arm_dir(write_arm(tmp_path / "data"))
    _, tests = pick_splits(arm.splits)
    st, a = _selection_run(arm, tmp_path / "a")
    _, b = _selection_run(_scrambled_tests(arm, tests), tmp_path / "b")
    assert a["selection"] == b["selection"]
    cand = a["selection"]["scores"]
    assert {"PTM", "LfS", "LfS-val", "LfS-val-ensemble", "LfS-val2-ensemble", "PKD", "PKD-val"} <= set(cand)
    # test-informed, then confirmed on independent arms: candidates again
    assert {"residual", "residual-ensemble", "PKD+residual-ensemble"} <= set(cand)
    assert a["selection"]["select_avg_rrmse"] == min(cand.values())
    for k in st.tests:
        assert a["rrmse"][k]["selected"] == a["rrmse"][k][a["selection"]["chosen"]]
    assert a["rrmse"]["N40"]["PKD"] != b["rrmse"]["N40"]["PKD"]   # the scramble did reach the test rows
    # the uncertainty band is scaled on the selection rows alone: the same scale, other test coverage
    ua, ub = a["uncertainty"]["splits"]["N400"], b["uncertainty"]["splits"]["N400"]
    assert ua["scale"] == ub["scale"] and ua["selection"] == ub["selection"] and ua["test"] != ub["test"]


def test_the_two_validation_roles_partition_the_recording():
    from pkd_jax.core.types import Samples
    from pkd_jax.recordings.splits import validation_roles
    s = Samples(jnp.zeros((7, 2)), jnp.zeros((7, 2)), jnp.zeros((7, 2)), jnp.asarray([1, 1, 0, 1, 1, 1, 1.0]))
    early, select = validation_roles(s)
    assert np.asarray(early.mask).tolist() == [1, 0, 0, 0, 1, 0, 1]
    assert np.asarray(select.mask).tolist() == [0, 1, 0, 1, 0, 1, 0]
    with pytest.raises(ValueError, match="selection part"):
        validation_roles(s._replace(mask=jnp.asarray([1, 0, 1, 0, 1, 0, 1.0])))


@pytest.mark.slow
def test_simulated_selection_ignores_the_test_set(tmp_path):
    sc = simstudy.StudyConfig(seeds=2, sizes=(5, 20), T_p=200, max_epochs=4, test=100, dense=400, pool=20,
                              beyond=True, chunk=None, learners=("LfS", "PKD", "residual"))
    st = simstudy.prepare_study(sim.load_arm(), sc)
    cells = simstudy.study_cells(st)
    done = {c[0]: simstudy.train_cell(st, c[1], c[2], c[3], tmp_path, c[0]) for c in cells}
    a = simstudy.assemble(st, cells, done)
    b = simstudy.assemble(st, cells, _scramble_sim(done))
    for t in a["teachers"]:
        assert a["teachers"][t]["selection"] == b["teachers"][t]["selection"]
        sel = a["teachers"][t]["selection"]
        assert "PTM" in sel["candidates"] and "LfS-val2-ensemble" in sel["candidates"]
        for j, m in enumerate(sel["chosen"]):
            assert a["teachers"][t]["selected"]["avg_mean"][j] == a["teachers"][t][m]["avg_mean"][j]
        assert a["teachers"][t]["PKD"] != b["teachers"][t]["PKD"]


def _scramble_sim(done: dict) -> dict:
    out = copy.deepcopy(done)
    rng = np.random.default_rng(1)
    for cell in out.values():
        for rows in cell["rows"].values():
            for row in rows:
                if isinstance(row, dict):
                    row["avg_mean"] = float(rng.uniform(50, 500))
    return out
