"""The reported winner (``selected``) is chosen from validation scores alone: scrambling every
test number changes the reported test numbers but never which candidate is selected."""
from __future__ import annotations

import copy

import numpy as np

from pkd_jax.studies import real_arm as realstudy
from pkd_jax.studies import data_efficiency as simstudy
from pkd_jax.arms import sim
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.experiment.results import select_on_valid
from synthetic_arm import write_arm


def test_select_on_valid_takes_the_lowest_score_and_the_declared_order_breaks_ties():
    assert select_on_valid({"PTM": 3.0, "LfS": 2.0, "PKD": 2.5}) == ("LfS", 2.0)
    assert select_on_valid({"PKD": 1.0, "LfS": 1.0}) == ("PKD", 1.0)


def _scramble_tests(done: dict, tests) -> dict:
    """The cells with every test row's numbers replaced (reversed ranks, large values)."""
    out = copy.deepcopy(done)
    rng = np.random.default_rng(0)
    for cell in out.values():
        for split in tests:
            for row in cell["rows"][split].values():
                if isinstance(row, dict):
                    for f in ("avg_mean", "avg_std"):
                        row[f] = (np.asarray(row[f]) * 0 + rng.uniform(50, 500, np.shape(row[f]))).tolist()
    return out


def test_real_arm_selection_ignores_the_test_splits(tmp_path):
    arm = load_arm_dir(write_arm(tmp_path / "data"))
    rc = realstudy.RealConfig(seeds=2, T_p=200, max_epochs=4, ablation=False, beyond=True, chunk=None,
                              learners=("LfS", "PKD", "residual"))
    st = realstudy.prepare(arm, rc)
    cells = realstudy.study_cells(st)
    done = {k: realstudy.train_cell(st, ln, spec, tmp_path) for k, ln, spec, _ in cells}
    a = realstudy.assemble(st, cells, done)
    b = realstudy.assemble(st, cells, _scramble_tests(done, st.tests))
    assert a["selection"] == b["selection"]
    cand = a["selection"]["valid_scores"]
    assert {"PTM", "LfS", "LfS-val", "LfS-val-ensemble", "LfS-val2-ensemble", "PKD", "PKD-val", "residual",
            "PKD+residual-ensemble"} <= set(cand)
    assert a["selection"]["valid_avg_rrmse"] == min(cand.values())
    for k in st.tests:
        assert a["rrmse"][k]["selected"] == a["rrmse"][k][a["selection"]["chosen"]]
    assert a["rrmse"]["N40"]["PKD"] != b["rrmse"]["N40"]["PKD"]   # the scramble did reach the test rows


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
