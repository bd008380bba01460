"""The pose-efficiency study (pkd_jax.studies.pose_efficiency) on a small synthetic pool: every
training row of every cell is a pool row and never a test pose, the planner's rows are distinct
and ignore the test split (scrambled test torques, identical plan), a finished study resumes
without training, and the targets read the curves as stated."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.arms.mtm import MTM_LIMITS
from pkd_jax.core.sampling import sample_q, sample_u, within
from pkd_jax.core.types import Samples
from pkd_jax.experiment.digests import array_digest
from pkd_jax.studies import pose_efficiency as pe
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_predict

PC = pe.PoseConfig(seeds=2, budgets=(8, 16), policies=("random", "planned"), T_p=200, max_epochs=12, draws=100)


def _rows(key, n, theta, noise=0.02):
    kq, ku, kn = jax.random.split(key, 3)
    q = sample_q(kq, n, MTM_LIMITS)
    u = sample_u(ku, n, 6)
    tau = ptm_predict(theta, q, u) + noise * jax.random.normal(kn, (n, 6))
    return Samples(q, u, tau, jnp.ones((n,), jnp.float32))


@pytest.fixture(scope="module")
def source():
    rng = np.random.default_rng(0)
    theta = PTMParams(jnp.asarray(rng.normal(0, 0.3, 10), jnp.float32),
                      jnp.asarray(rng.normal(0, 0.05, (6, 5)), jnp.float32),
                      jnp.asarray(rng.normal(0, 0.05, (6, 5)), jnp.float32))
    k = jax.random.PRNGKey(3)
    grid = _rows(jax.random.fold_in(k, 0), 64, theta)
    grid = grid._replace(mask=grid.mask.at[5].set(0.0))          # a flagged row: never a candidate
    valid = _rows(jax.random.fold_in(k, 1), 20, theta)
    test = _rows(jax.random.fold_in(k, 2), 30, theta)
    return pe.Source("SYN_1", "pool", grid, valid, {"test": test}, theta, {"source": "synthetic"}, MTM_LIMITS,
                     {"data": array_digest(*(np.asarray(x) for s in (grid, valid, test) for x in s))})


@pytest.fixture(scope="module")
def study(source, tmp_path_factory):
    out = tmp_path_factory.mktemp("pose")
    pp = pe.prepare(source, PC)
    done, order, planned = pe.cells(pp, out)
    return out, pp, done, order, planned


def test_every_training_row_is_a_pool_row_and_never_a_test_pose(source, study):
    _, _, done, order, planned = study
    assert order == ["full", "random_8", "random_16", "planned_8", "planned_16"]
    ok = set(np.flatnonzero(np.asarray(source.grid.mask) > 0).tolist())
    test_q = {tuple(r) for r in np.asarray(source.tests["test"].q).round(6).tolist()}
    grid_q = np.asarray(source.grid.q)
    for key in order:
        idx = done[key]["index_first_seed"]
        assert set(idx) <= ok, key                                # usable pool rows only (row 5 is flagged)
        assert len(set(idx)) == len(idx) == done[key]["rows"]
        assert not {tuple(r) for r in grid_q[idx].round(6).tolist()} & test_q
    for b, rec in planned.items():
        assert len(set(rec["index"])) == b and set(rec["index"]) <= ok
        assert within(grid_q[rec["index"]], MTM_LIMITS).all()
    assert set(planned[8]["index"]) < set(planned[16]["index"])   # a round adds rows to the last one's
    r8, r16 = (pe.random_rows(source, b, 2, PC.seed, 16) for b in (8, 16))
    np.testing.assert_array_equal(r16.index[:, :8], r8.index)    # random rows are nested over budgets
    assert not np.array_equal(r16.index[0], r16.index[1])         # and differ between seeds


def test_the_plan_ignores_the_test_split(source, study, tmp_path):
    _, _, _, _, planned = study
    scrambled = source.tests["test"]._replace(tau=source.tests["test"].tau[::-1] * 3.0)
    src2 = source._replace(tests={"test": scrambled})
    _, _, planned2 = pe.cells(pe.prepare(src2, PC._replace(policies=("planned",))), tmp_path)
    assert planned2 == planned


def test_a_finished_study_resumes_without_training(study, monkeypatch):
    out, pp, done, order, _ = study

    def no_training(*a, **k):
        raise AssertionError("a finished cell was trained again")

    monkeypatch.setattr(pe, "train_cell", no_training)
    again, order2, _ = pe.cells(pp, out)
    assert order2 == order
    assert {k: v["rrmse"] for k, v in again.items()} == {k: v["rrmse"] for k, v in done.items()}
    path = pe.members_path(out, "random_8")
    kept = path.read_bytes()
    path.write_bytes(b"broken")                                   # a damaged members file: that cell retrains
    try:
        with pytest.raises(AssertionError, match="trained again"):
            pe.cells(pp, out)
    finally:
        path.write_bytes(kept)


def test_intervals_and_targets_read_the_cells(source, study):
    out, pp, done, _, _ = study
    res = pe.assemble(pp, done, out)["test"]
    ens = np.asarray(done["planned_16"]["rrmse"]["test"]["ensemble"]).mean()
    assert res["curves"]["planned"]["16"]["ensemble"]["value"] == pytest.approx(ens, abs=2e-3)
    lo, hi = res["curves"]["planned"]["16"]["ensemble"]["ci95"]
    assert lo <= ens <= hi
    full = res["differences"]["random - full grid"]["16"]["PKD"]["value"]
    assert full == pytest.approx(res["curves"]["random"]["16"]["PKD"]["value"] - res["lines"]["full-grid PKD"]["value"],
                                 abs=2e-3)
    d = res["differences"]["planned - random"]["8"]["ensemble"]
    assert d["value"] == pytest.approx(res["curves"]["planned"]["8"]["ensemble"]["value"]
                                       - res["curves"]["random"]["8"]["ensemble"]["value"], abs=2e-3)


def test_targets_state_what_the_numbers_show():
    cur = lambda v: {"PKD": {"value": v + 1, "ci95": [v, v + 2]}, "ensemble": {"value": v, "ci95": [v - 1, v + 1]}}  # noqa: E731
    diff = lambda v, lo, hi: {"PKD": {}, "ensemble": {"value": v, "ci95": [lo, hi]}}  # noqa: E731
    res = {"lines": {"PTM": {"value": 30.0}, "full-grid PKD ensemble": {"value": 27.0}},
           "curves": {"planned": {"32": cur(28.0), "128": cur(27.4), "512": cur(26.0)},
                      "random": {"32": cur(29.0), "128": cur(27.6), "512": cur(27.2)}},
           "differences": {"planned - random": {"32": diff(-0.5, -1.0, -0.1), "128": diff(0.2, -0.3, 0.7),
                                                "512": diff(-2.0, -3.0, -1.0)}}}
    t = pe.targets(res)
    assert t["reference"] == "full-grid PKD ensemble"
    assert t["planned_within"] == {"budget": 128, "value": 27.4, "minus_reference": 0.4, "met": True}
    assert t["planned_vs_random"]["no_worse_everywhere"] is False          # +0.2 at 128 rows
    assert t["planned_vs_random"]["better_with_interval_at"] == [32]       # 512 is beyond 256
    assert t["smallest_budget_within"] == {"planned": 128, "random": 512}
    res["lines"]["full-grid selected"] = {"value": 26.5}
    assert pe.targets(res)["planned_within"]["met"] is False               # 27.4 - 26.5 > 0.5


def test_a_reference_file_is_read_or_refused_by_name(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        pe.reference_from_results(bad, "MTML_1")
    with pytest.raises(FileNotFoundError, match="none.json: no such file"):
        pe.reference_from_results(tmp_path / "none.json", "MTML_1")
    other = tmp_path / "other.json"
    other.write_text('{"arm": "MTML_2"}')
    with pytest.raises(ValueError, match="results of 'MTML_2', not of 'MTML_1'"):
        pe.reference_from_results(other, "MTML_1")
    good = tmp_path / "good.json"
    good.write_text('{"arm": "MTML_1", "selection": {"chosen": "ensemble"}, "provenance": {"commit": "abc"},'
                    ' "rrmse": {"N400": {"selected": {"avg_mean": 26.9}}, "N40": {"PTM": {"avg_mean": 30.0}}}}')
    assert pe.reference_from_results(good, "MTML_1") == {
        "N400": {"value": 26.9, "row": "ensemble", "source": str(good), "commit": "abc"}}
    good.write_text('{"arm": "MTML_1", "rrmse": {}}')
    with pytest.raises(ValueError, match="not a real-arm study's results.json"):
        pe.reference_from_results(good, "MTML_1")
