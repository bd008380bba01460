"""The pose-efficiency study (pkd_jax.studies.pose_efficiency) on a small synthetic pool: every
member of a cell trains on the same rows, as many distinct rows as the budget; every training row
is a pool row and never a test pose; random replicates differ and are nested over budgets; the
rows teacher sees the cell's rows only; the space-filling design is nested, balanced and inside
the limits; the planner's rows are distinct and ignore the test split (scrambled test torques,
identical choices); a finished study resumes without training; the targets read the curves as
stated."""
from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import cli_error
from pkd_jax.arms.mtm import MTM_LIMITS
from pkd_jax.arms.recorded_grid import GRID_STREAM
from pkd_jax.core.sampling import grid_configurations, make_limits, sample_q, sample_u, within
from pkd_jax.core.streams import stream_key, stream_rng
from pkd_jax.core.types import Samples
from pkd_jax.experiment.digests import array_digest
from pkd_jax.experiment.pose_planning import space_filling
from pkd_jax.experiment.store import CellStore, members_path
from pkd_jax.studies import pose_efficiency as pe
from pkd_jax.studies.pose_efficiency import study as pe_study
from pkd_jax.studies.pose_efficiency import training
from pkd_jax.studies.pose_efficiency.policies import FILL_NOISE, PLANNED_NOISE, RANDOM_NOISE, RANDOM_STREAM
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_predict

pytestmark = pytest.mark.xdist_group("pose_study")
"""One worker runs this module, so its module fixtures (a whole small study) are computed once."""

PC = pe.PoseConfig(seeds=2, budgets=(8, 16), policies=("random", "planned"), teachers=("json", "rows"), replicates=2,
                   T_p=200, max_epochs=12, draws=100)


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
    return pe.PoolSource("SYN_1", grid, valid, {"test": test}, theta, {"source": "synthetic"}, MTM_LIMITS,
                     {"data": array_digest(*(np.asarray(x) for s in (grid, valid, test) for x in s))})


@pytest.fixture(scope="module")
def sim_source(source):
    """The same arm simulated: any pose inside the limits can be measured (the teacher plus noise)."""

    def measure(q, u, key):
        q, u = jnp.asarray(np.asarray(q, np.float32)), jnp.asarray(np.asarray(u, np.float32))
        tau = ptm_predict(source.theta, q, u) + 0.02 * jax.random.normal(key, q.shape)
        return Samples(q, u, tau, jnp.ones((q.shape[0],), jnp.float32))

    return pe.SimSource("SIM_1", *source[1:], measure, np.asarray(source.grid.q, np.float64))


@pytest.fixture(scope="module")
def study(source, tmp_path_factory):
    """The study's cells, with the rows every computed cell was trained on (train_grid's sys;
    the planner's bootstrap members, trained without test sets, apart in ``seen.boot``)."""
    out = tmp_path_factory.mktemp("pose")
    pp = pe.prepare(source, PC)
    seen, train_grid = [], training.train_grid
    boot = []

    def spy(cfg, hp, grid, keys, sys, valid, tests, *a, **k):
        (seen if tests else boot).append(Samples(*(np.asarray(x) for x in sys)))
        return train_grid(cfg, hp, grid, keys, sys, valid, tests, *a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(training, "train_grid", spy)
        done, order, planned = pe.cells(pp, out)
    seen = Seen(seen)
    seen.boot = boot
    return out, pp, done, order, planned, seen


class Seen(list):
    """The cells' training sets, in order, and ``boot``: the bootstrap members' of every round."""


@pytest.mark.slow
def test_every_member_of_a_cell_trains_on_the_same_distinct_rows(source, study):
    _, _, done, order, _, seen = study
    assert len(seen) == len(order)
    for key, sys in zip(order, seen):
        for x in sys:                                             # (seeds, rows, ...): identical across seeds
            np.testing.assert_array_equal(x, np.broadcast_to(x[:1], x.shape), err_msg=key)
        live = np.asarray(sys.mask[0]) > 0
        b = done[key]["budget"]
        assert live.sum() == b == done[key]["distinct_rows"] == done[key]["rows"], key
        qu = np.concatenate([sys.q[0][live], sys.u[0][live]], axis=1)
        assert len(np.unique(qu, axis=0)) == b, key
        np.testing.assert_array_equal(sys.q[0][live], np.asarray(source.grid.q)[done[key]["index"]], err_msg=key)


@pytest.mark.slow
def test_the_planners_members_are_bootstrap_resamples_of_the_rows_recorded_so_far(source, study):
    """Each planning round trains its members on the rows recorded so far, every member with its
    own bootstrap counts of them (summing to their number) as the mask; the planned cell of the
    next budget trains on those rows plus the round's new pool rows."""
    _, _, done, _, _, seen = study
    assert len(seen.boot) == len(PC.teachers)                     # budgets 8, 16: one round per teacher
    grid_q = np.asarray(source.grid.q)
    for t, sys in zip(PC.teachers, seen.boot):
        start = done[f"planned_{t}_r0_8"]["index"]
        counts = np.asarray(sys.mask)
        for x in (sys.q, sys.u, sys.tau):                         # the same padded rows for every member
            np.testing.assert_array_equal(x, np.broadcast_to(x[:1], x.shape))
        np.testing.assert_array_equal(sys.q[0][:8], grid_q[start])
        assert counts.shape == (PC.seeds, 16) and np.all(counts[:, 8:] == 0)
        assert np.all(counts == np.round(counts)) and np.all(counts.sum(1) == 8)
        assert not np.array_equal(counts[0], counts[1])           # the members resample differently
        big = done[f"planned_{t}_r0_16"]["index"]
        assert big[:8] == start and len(set(big)) == 16 and 5 not in big     # row 5 is flagged


@pytest.mark.slow
def test_every_training_row_is_a_pool_row_and_never_a_test_pose(source, study):
    _, _, done, order, planned, _ = study
    cells = [f"random_{t}_r{r}_{b}" for r in range(2) for t in ("json", "rows") for b in (8, 16)]
    assert order == ["full_json", "full_rows", *cells, "planned_json_r0_8", "planned_json_r0_16",
                     "planned_rows_r0_8", "planned_rows_r0_16"]
    ok = set(np.flatnonzero(np.asarray(source.grid.mask) > 0).tolist())
    test_q = {tuple(r) for r in np.asarray(source.tests["test"].q).round(6).tolist()}
    grid_q = np.asarray(source.grid.q)
    fill = pe.spacefill_rows(source, 16, 0)                       # the space-filling rows, as a cell would take them
    assert pe.distinct_rows(fill) == 16
    for key, idx in [(k, done[k]["index"]) for k in order] + [("spacefill", fill.index.tolist())]:
        assert set(idx) <= ok, key                                # usable pool rows only (row 5 is flagged)
        assert len(set(idx)) == len(idx) == (done[key]["rows"] if key in done else 16)
        assert not {tuple(r) for r in grid_q[idx].round(6).tolist()} & test_q
    for t in ("json", "rows"):
        for b, rec in planned[t].items():
            idx = done[f"planned_{t}_r0_{b}"]["index"]
            assert len(set(idx)) == b and set(idx) <= ok and within(grid_q[idx], MTM_LIMITS).all()
            np.testing.assert_array_equal(np.asarray(rec["q"]), grid_q[idx])     # the plan's CSV: those rows
            np.testing.assert_array_equal(np.asarray(rec["u"]), np.asarray(source.grid.u)[idx])
        assert set(done[f"planned_{t}_r0_8"]["index"]) < set(done[f"planned_{t}_r0_16"]["index"])   # a round adds rows
    assert planned["json"][8] == planned["rows"][8]               # the space-filling start needs no teacher
    assert done["random_json_r0_8"]["index"] == done["random_rows_r0_8"]["index"]   # both teachers, the same rows


@pytest.mark.slow
def test_replicates_differ_and_are_nested_over_budgets(source, sim_source):
    ok = np.flatnonzero(np.asarray(source.grid.mask) > 0)
    r0 = pe.random_rows(source, 8, 0, 0, 16)
    np.testing.assert_array_equal(r0.index, stream_rng(0, RANDOM_STREAM, 0).permutation(ok)[:8])
    np.testing.assert_array_equal(pe.random_rows(source, 16, 0, 0, 16).index[:8], r0.index)
    assert set(pe.random_rows(source, 8, 1, 0, 16).index.tolist()) != set(r0.index.tolist())
    fill = pe.spacefill_rows(source, 16, 0, 0, 16).index          # a pool's k-centre: nested, one replicate
    np.testing.assert_array_equal(pe.spacefill_rows(source, 8, 1, 0, 16).index, fill[:8])
    for rows in (pe.random_rows, pe.spacefill_rows):              # a simulated arm: poses anywhere inside the limits
        a, a16, b = rows(sim_source, 8, 0, 0, 16), rows(sim_source, 16, 0, 0, 16), rows(sim_source, 8, 1, 0, 16)
        for x, y in zip(a.sys, a16.sys):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[:8])
        assert not np.isin(np.asarray(a.sys.q), np.asarray(b.sys.q)).all()
        assert within(np.asarray(a16.sys.q), MTM_LIMITS, tol=1e-5).all() and pe.distinct_rows(a16) == 16
    assert pe.replicates_of(sim_source, PC, "spacefill") == 2 and pe.replicates_of(source, PC, "spacefill") == 1
    assert pe.replicates_of(source, PC, "random") == 2 and pe.replicates_of(source, PC, "planned") == 1


@pytest.mark.slow
def test_the_rows_teacher_sees_only_the_cells_rows(source, study, monkeypatch):
    _, _, done, _, _, _ = study
    monkeypatch.setattr(training, "_ROWS_TEACHERS", {})          # every fit below computed afresh
    rows = pe.random_rows(source, 8, 0, 0, 16)
    theta, info = pe.cell_teacher(source, rows, "rows")
    assert done["random_rows_r0_8"]["teacher_info"] == info
    assert pe.cell_teacher(source, rows, "json")[0] is source.theta
    tau = np.asarray(source.grid.tau).copy()
    outside = np.setdiff1d(np.arange(len(tau)), rows.index)
    tau[outside] = -3.0 * tau[outside][::-1]                      # every pool row not in the cell scrambled
    src2 = source._replace(grid=source.grid._replace(tau=jnp.asarray(tau)))
    rows2 = pe.random_rows(src2, 8, 0, 0, 16)
    np.testing.assert_array_equal(rows2.index, rows.index)
    training._ROWS_TEACHERS.clear()
    theta2, info2 = pe.cell_teacher(src2, rows2, "rows")
    assert info2 == info
    for x, y in zip(theta, theta2):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    inside = np.asarray(source.grid.tau).copy()
    inside[rows.index[0]] += 1.0                                  # a row of the cell does change it
    theta3, _ = pe.cell_teacher(source, source._replace(grid=source.grid._replace(tau=jnp.asarray(inside))).rows_at(
        rows.index), "rows")
    assert any(not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(theta3, theta))


@pytest.mark.slow
def test_every_choice_ignores_the_test_split(source, study, tmp_path, monkeypatch):
    _, _, done, _, planned, _ = study
    monkeypatch.setattr(training, "_ROWS_TEACHERS", {})          # the teachers fitted afresh
    scrambled = source.tests["test"]._replace(tau=source.tests["test"].tau[::-1] * 3.0)
    src2 = source._replace(tests={"test": scrambled})
    for rows in (pe.random_rows, pe.spacefill_rows):
        np.testing.assert_array_equal(rows(src2, 16, 1, 0, 16).index, rows(source, 16, 1, 0, 16).index)
    again, _, planned2 = pe.cells(pe.prepare(src2, PC._replace(policies=("planned",), teachers=("rows",))), tmp_path)
    assert planned2["rows"] == planned["rows"]
    for key in ("full_rows", "planned_rows_r0_8", "planned_rows_r0_16"):
        for f in ("teacher_info", "stop_epoch", "rows_digest", "index"):
            assert again[key][f] == done[key][f], (key, f)


def test_k_centre_takes_the_middle_then_the_ends_then_the_halves():
    q = np.linspace(-1.0, 1.0, 9)[:, None]
    f = space_filling(5, cand=q, cand_u=np.zeros_like(q))
    np.testing.assert_allclose(f.q.ravel(), [0.0, -1.0, 1.0, -0.5, 0.5])
    np.testing.assert_array_equal(space_filling(9, cand=q, cand_u=np.zeros_like(q)).index[:5], f.index)   # nested
    assert f.index.tolist() == [4, 0, 8, 2, 6]


def test_k_centre_balances_the_directions_of_poses_recorded_twice():
    """A grid walked out (u = 1) and back (u = 0), the back poses 0.01 rad off: every
    configuration is taken once before any twice and, while there is a choice (up to one row per
    configuration), each joint's count of u = 1 stays within 1 of half the rows."""
    limits = make_limits([-60, -40, -30], [60, 40, 30])
    g = grid_configurations(limits, 4)
    cand = np.concatenate([g, g[::-1] + 0.01])
    cand_u = np.concatenate([np.ones_like(g), np.zeros_like(g)])
    f = space_filling(len(cand), limits, cand, cand_u)
    assert sorted(f.index.tolist()) == list(range(len(cand)))
    config = f.index % len(g)
    config[f.index >= len(g)] = len(g) - 1 - config[f.index >= len(g)]
    assert len(set(config[:len(g)].tolist())) == len(g)
    for m in range(1, len(g) + 1):
        assert np.abs(f.u[:m].sum(0) - m / 2).max() <= 1.0, m
    with pytest.raises(ValueError, match="exceeds the 128 candidates"):
        space_filling(129, limits, cand, cand_u)


def test_the_sobol_design_is_nested_balanced_and_inside_the_limits():
    f = space_filling(300, MTM_LIMITS, seed=[0, 1])
    assert f.index is None and within(f.q, MTM_LIMITS).all()
    small = space_filling(50, MTM_LIMITS, seed=[0, 1])
    np.testing.assert_array_equal(small.q, f.q[:50])
    np.testing.assert_array_equal(small.u, f.u[:50])
    for m in range(1, 301):
        assert np.abs(f.u[:m].sum(0) - m / 2).max() <= 1.0, m
    assert not np.array_equal(space_filling(50, MTM_LIMITS, seed=[0, 2]).q, small.q)   # another replicate


@pytest.mark.slow
def test_a_finished_study_resumes_without_training(study, monkeypatch):
    out, pp, done, order, _, _ = study

    def no_training(*a, **k):
        raise AssertionError("a finished cell was trained again")

    monkeypatch.setattr(training, "train_cell", no_training)
    again, order2, _ = pe.cells(pp, out)
    assert order2 == order
    assert {k: v["rrmse"] for k, v in again.items()} == {k: v["rrmse"] for k, v in done.items()}
    path, cell = members_path(out, "random_json_r0_8"), out / "cells" / "random_json_r0_8.json"
    kept, kept_cell = path.read_bytes(), cell.read_bytes()
    path.write_bytes(b"broken")                                   # a damaged members file: that cell retrains
    try:
        with pytest.raises(AssertionError, match="trained again"):
            pe.cells(pp, out)
        got, why = CellStore(out, pp.src.inputs).lookup("random_json_r0_8")
        assert got is None and "members file" in why              # the store judges the cell stale
    finally:
        path.write_bytes(kept)
        cell.write_bytes(kept_cell)                               # the study as it was, for the tests below


@pytest.mark.slow
def test_intervals_and_targets_read_the_cells(source, study):
    out, pp, done, _, _, _ = study
    both = pe.assemble(pp, done, out)["test"]
    res = both["json"]
    ens = np.asarray(done["planned_json_r0_16"]["rrmse"]["test"]["ensemble"]).mean()
    assert res["curves"]["planned"]["16"]["ensemble"]["value"] == pytest.approx(ens, abs=2e-3)
    lo, hi = res["curves"]["planned"]["16"]["ensemble"]["ci95"]
    assert lo <= ens <= hi
    ens_r = np.mean([np.asarray(done[f"random_json_r{r}_16"]["rrmse"]["test"]["ensemble"]).mean() for r in (0, 1)])
    assert res["curves"]["random"]["16"]["ensemble"]["value"] == pytest.approx(ens_r, abs=2e-3)
    assert res["curves"]["random"]["16"]["ensemble"]["replicates"] == 2
    per = np.mean([np.asarray(done[f"random_json_r{r}_16"]["rrmse"]["test"]["per_seed"]).mean() for r in (0, 1)])
    assert res["curves"]["random"]["16"]["PKD"]["value"] == pytest.approx(per, abs=2e-3)
    full = res["differences"]["random - full grid"]["16"]["PKD"]["value"]
    assert full == pytest.approx(res["curves"]["random"]["16"]["PKD"]["value"] - res["lines"]["full-grid PKD"]["value"],
                                 abs=2e-3)
    d = res["differences"]["planned - random"]["8"]["ensemble"]
    assert d["value"] == pytest.approx(res["curves"]["planned"]["8"]["ensemble"]["value"]
                                       - res["curves"]["random"]["8"]["ensemble"]["value"], abs=2e-3)
    rows = both["rows"]
    teacher = np.mean([np.asarray(done[f"random_rows_r{r}_8"]["rrmse"]["test"]["teacher"]).mean() for r in (0, 1)])
    assert rows["curves"]["random"]["8"]["PTM"]["value"] == pytest.approx(teacher, abs=2e-3)
    assert "PTM" not in res["curves"]["random"]["8"]
    d = rows["differences"]["random: rows - json teacher"]["8"]["ensemble"]["value"]
    assert d == pytest.approx(rows["curves"]["random"]["8"]["ensemble"]["value"]
                              - res["curves"]["random"]["8"]["ensemble"]["value"], abs=2e-3)


def test_targets_state_what_the_numbers_show():
    diff = lambda v, lo, hi: {"PKD": {}, "ensemble": {"value": v, "ci95": [lo, hi]}}
    res = {"lines": {"PTM": {"value": 30.0}, "full-grid PKD ensemble": {"value": 27.0}},
           "differences": {"planned - random": {"32": diff(-0.5, -1.0, -0.1), "128": diff(0.2, -0.3, 0.7),
                                                "512": diff(-2.0, -3.0, -1.0), "2048": diff(0.9, 0.5, 1.3)},
                           "planned - spacefill": {"32": diff(-0.3, -0.6, -0.1), "128": diff(-0.1, -0.4, 0.2),
                                                   "512": diff(-0.4, -0.7, -0.2)},
                           "planned - full grid": {"32": diff(1.2, 0.8, 1.6), "128": diff(0.4, 0.1, 0.7),
                                                   "512": diff(-0.2, -0.5, 0.1)},
                           "random - full grid": {"32": diff(2.0, 1.5, 2.5), "128": diff(0.8, 0.5, 1.1)}}}
    t = pe.targets(res, seconds_per_row=1.5)
    assert t["reference"] == "full-grid PKD ensemble" and t["reference_value"] == 27.0
    r = t["planned_vs_random"]
    assert r["no_worse_everywhere"] is False and r["met"] is False          # +0.2 at 128 rows (2048 is beyond 512)
    assert r["better_with_interval_at"] == [32, 512] and "2048" not in r["differences"]
    s = t["planned_vs_spacefill"]
    assert s["no_worse_everywhere"] is True and s["better_with_interval_at"] == [32, 512] and s["met"] is True
    assert t["smallest_budget_within"] == {"planned": {"budget": 128, "difference": 0.4, "ci95": [0.1, 0.7],
                                                       "recording_min": 3.2},
                                           "random": None}
    assert pe.targets(res, need=3)["planned_vs_spacefill"]["met"] is False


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


def test_config_rejects_impossible_settings(tmp_path, capsys, sweep):
    """PoseConfig.validate makes every check of the command line (a Python caller gets them too);
    the script reports the same message as one line, exit 2."""
    ref = tmp_path / "ref.json"
    ref.write_text("{}")
    bad = {"--seeds must be >= 1, got 0": dict(seeds=0),
           "--replicates must be >= 1, got 0": dict(replicates=0),
           "--teacher-samples must be >= 1, got 0": dict(T_p=0),
           "--max-epochs must be >= 1, got -1": dict(max_epochs=-1),
           "--candidates must be >= 1, got 0": dict(candidates=0),
           "--budgets must be >= 1, got 0": dict(budgets=(32, 0)),
           "--budgets: give one budget at least": dict(budgets=()),
           "--policies: unknown ['sobol']; known: ['grid', 'random', 'spacefill', 'planned']": dict(policies=("sobol",)),
           "--teachers: unknown ['dvrk']": dict(teachers=("json", "dvrk")),
           "--teachers: give one at least": dict(teachers=()),
           "--group must be 'auto', 'all' or an integer >= 1, got 'two'": dict(group="two"),
           "--draws must be >= 100, got 99": dict(draws=99),
           "--seconds-per-row must be > 0, got 0.0": dict(seconds_per_row=0.0),
           "--arms: give one arm at least": dict(arms=()),
           "--real-results 'MTML_1': expected ARM=FILE": dict(real_results=("MTML_1",)),
           "--real-results '=x.json': expected ARM=FILE": dict(real_results=("=x.json",)),
           "--real-results names 'MTML_1' twice": dict(real_results=(f"MTML_1={ref}", f"MTML_1={ref}")),
           f"--real-results MTML_2: no file {tmp_path / 'none.json'}": dict(
               real_results=(f"MTML_1={ref}", f"MTML_2={tmp_path / 'none.json'}"))}
    for msg, kw in bad.items():
        with pytest.raises(ValueError) as e:
            pe.PoseConfig(**kw).validate()
        assert msg in str(e.value), (msg, str(e.value))
    assert pe.real_references([f"MTML_1={ref}", "twin=" + str(ref)]) == {"MTML_1": str(ref), "twin": str(ref)}
    c = pe.PoseConfig(group="all", budgets=[64, 32], arms=["twin"], data_dir=tmp_path).validate()
    assert (c.group, c.budgets, c.arms, c.data_dir) == (None, (64, 32), ("twin",), str(tmp_path))
    assert pe.PoseConfig(group="3").validate().group == 3 and c.validate() == c
    script = sweep("pose_efficiency")
    for args, msg in ((["--draws", "50"], "--draws must be >= 100, got 50"),
                      (["--real-results", "MTML_1"], "--real-results 'MTML_1': expected ARM=FILE (e.g. "
                                                     "MTML_34863=results/real/MTML_34863/results.json)")):
        line = cli_error(capsys, script.main, ["--out", str(tmp_path / "o"), *args])
        assert line.endswith(f"error: {msg}"), line
    assert not (tmp_path / "o").exists()


def test_the_command_line_builds_the_config_of_python(tmp_path, sweep, monkeypatch):
    """The script hands run() the Config a Python caller writes: the defaults, the quick preset
    with options over it, every option; --out defaults to results/pose_efficiency."""
    script = sweep("pose_efficiency")
    seen = []
    monkeypatch.setattr(script, "run", lambda cfg, out, *, recompute=False, argv=None: seen.append(
        (cfg, out, recompute, argv)))
    ref = tmp_path / "ref.json"
    ref.write_text("{}")
    script.main([])
    assert seen[-1] == (pe.PoseConfig().validate(), "results/pose_efficiency", False, [])
    assert seen[-1][0].data_dir == "../shared/data/dfnn4gcc" and seen[-1][0].arms is None
    args = ["--quick", "--arms", "twin", "MTML_1", "--budgets", "16", "48", "--group", "all", "--seed", "3",
            "--real-results", f"MTML_1={ref}", "--seconds-per-row", "2.5", "--out", str(tmp_path), "--recompute"]
    script.main(args)
    quick = pe.PoseConfig.quick(arms=("twin", "MTML_1"), budgets=(16, 48), group=None, seed=3,
                                real_results=(f"MTML_1={ref}",), seconds_per_row=2.5)
    assert seen[-1] == (quick, str(tmp_path), True, args)
    assert (quick.seeds, quick.replicates, quick.T_p, quick.max_epochs, quick.draws) == (2, 2, 2000, 150, 200)
    full = ["--seeds", "4", "--budgets", "8", "--policies", "grid", "planned", "--teachers", "rows", "--replicates", "3",
            "--teacher-samples", "500", "--max-epochs", "40", "--group", "2", "--draws", "300", "--seed", "1",
            "--data-dir", str(tmp_path), "--candidates", "99"]
    script.main(full)
    assert seen[-1][0] == pe.PoseConfig(seeds=4, budgets=(8,), policies=("grid", "planned"), teachers=("rows",),
                                        replicates=3, T_p=500, max_epochs=40, group=2, draws=300, seed=1,
                                        data_dir=str(tmp_path), candidates=99)


def test_run_resolves_the_arms_and_gathers_their_targets(tmp_path, monkeypatch):
    """run() over the arms: by default the twin (its grid in the pattern of the first arm with a
    gc json) and every arm with a gc json; each source to run_on with the Config and its
    reference; summary.json of the targets. An arm without a folder, or a reference of an arm
    not studied, is refused before anything runs."""
    data = tmp_path / "data"
    for name, gc in (("MTMR_2", True), ("MTML_1", True), ("PSM_3", False)):
        (data / name / "real").mkdir(parents=True)
        if gc:
            (data / name / "real" / f"gc-{name.replace('_', '-')}.json").write_text("{}")
    ref = tmp_path / "ref.json"
    ref.write_text("{}")
    calls = []

    class Src(tuple):                                             # a source as (kind, its arguments...)
        name = property(lambda self: "twin" if self[0] == "twin" else self[1].name)

    monkeypatch.setattr(pe_study, "twin_source", lambda pattern, seed, n_candidates: Src(("twin", pattern, seed, n_candidates)))
    monkeypatch.setattr(pe_study, "real_source", lambda d: Src(("real", d)))
    monkeypatch.setattr(pe_study, "reference_from_results", lambda path, name: {"from": path, "arm": name})

    def run_on(src, pc, out, argv=None, recompute=False, reference=None):
        calls.append((src, pc, out, argv, recompute, reference))
        return {"targets": {"t": src[0]}, "wall_s": 1.0, "config": {"device": "cpu"}}

    monkeypatch.setattr(pe_study, "run_on", run_on)
    cfg = pe.PoseConfig.quick(data_dir=data, seed=4, candidates=77, real_results=(f"MTML_1={ref}",))
    summary = pe.run(cfg, tmp_path / "out", recompute=True, argv=["x"])
    v = cfg.validate()
    assert calls == [(("twin", data / "MTML_1", 4, 77), v, tmp_path / "out" / "twin", ["x"], True, None),
                     (("real", data / "MTML_1"), v, tmp_path / "out" / "MTML_1", ["x"], True,
                      {"from": str(ref), "arm": "MTML_1"}),
                     (("real", data / "MTMR_2"), v, tmp_path / "out" / "MTMR_2", ["x"], True, None)]
    assert summary == json.loads((tmp_path / "out" / "summary.json").read_text()) == {
        a: {"targets": {"t": k}, "wall_s": 1.0, "device": "cpu"}
        for a, k in (("twin", "twin"), ("MTML_1", "real"), ("MTMR_2", "real"))}
    calls.clear()
    pe.run(cfg._replace(arms=("PSM_3",), real_results=()), tmp_path / "out2")
    assert calls[0][0] == ("real", data / "PSM_3") and len(calls) == 1
    calls.clear()
    with pytest.raises(ValueError, match=f"--arms MTML_9: no folder {data / 'MTML_9'}"):
        pe.run(cfg._replace(arms=("twin", "MTML_9")), tmp_path / "out3")
    with pytest.raises(ValueError, match=r"--real-results for \['MTML_1'\], which are not among --arms \['twin'\]"):
        pe.run(cfg._replace(arms=("twin",)), tmp_path / "out3")
    pe.run(cfg._replace(data_dir=tmp_path / "none", real_results=()), tmp_path / "out4")   # no data: the twin alone
    assert calls == [(("twin", None, 4, 77), cfg._replace(data_dir=tmp_path / "none", real_results=()).validate(),
                      tmp_path / "out4" / "twin", None, False, None)]
    assert not (tmp_path / "out3").exists()


def test_a_cells_stored_configuration_holds_no_source_field(source):
    """The configuration every cell stores (its key with the rows and the teacher) is the
    training's alone: the sources, the intervals and the figures' hours axis are not in it."""
    base = pe.prepare(source, PC).setting
    assert set(base) == {"arm", "kind", "seeds", "T_p", "max_epochs", "learner", "cfg", "hyper", "grid", "cell_format"}
    assert (base["seeds"], base["T_p"], base["max_epochs"], base["cell_format"]) == (2, 200, 12, 2)
    other = PC._replace(data_dir="elsewhere", arms=("twin",), real_results=("A=b",), candidates=5, seconds_per_row=3.0,
                        draws=500, group=None)
    assert pe.prepare(source, other).setting == base


@pytest.mark.slow
def test_run_source_resumes_the_cells_and_reports(source, study, monkeypatch):
    """run_on on a finished study's folder trains nothing and writes the report, its hours
    axis at the Config's seconds per row."""
    out, _, done, _, _, _ = study

    def no_training(*a, **k):
        raise AssertionError("a finished cell was trained again")

    monkeypatch.setattr(training, "train_cell", no_training)
    r = pe.run_on(source, PC._replace(seconds_per_row=3600.0, arms=("SYN_1",)), out)
    assert r["config"]["seconds_per_row"] == 3600.0 and set(r["cells"]) == set(done)
    assert json.loads((out / "results.json").read_text())["targets"] == json.loads(json.dumps(r["targets"]))
    csv = (out / "results.csv").read_text().splitlines()
    row = next(ln for ln in csv if ln.startswith("test,json,random,16,ensemble,"))
    assert row.endswith(",2,16.0")                                 # 16 rows at an hour a row, 2 replicates


def test_the_planned_policy_and_the_shipped_planner_plan_the_same_rows(tmp_path, monkeypatch):
    """The study's planning round (plan_round on a simulated arm: every candidate, directions
    chosen) and the shipped planner (pkd_jax.studies.plan_poses.run, sweeps/plan_poses.py) plan the
    same rows from the same members, recorded rows, early-stopping rows, candidates, teacher and
    seed; run walks them in its approach path from the home pose."""
    from types import SimpleNamespace

    from pkd_jax.core.types import DualNet, Stats
    from pkd_jax.deploy.export import export_ensemble
    from pkd_jax.deploy.numpy_model import load_model
    from pkd_jax.deploy.settings import settings_from_dvrk
    from pkd_jax.experiment.pose_planning import approach_path, candidate_pool
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    from pkd_jax.recordings.splits import pick_splits, validation_roles
    from pkd_jax.studies import plan_poses
    from pkd_jax.teacher.mlse4pol import from_dvrk_json
    from synthetic_arm import write_arm

    arm_dir = write_arm(tmp_path)
    arm = load_arm_dir(arm_dir)
    rng = np.random.default_rng(5)
    m, widths = 6, (12, 16, 16, 6)

    def net():
        return [(rng.normal(0, 1 / np.sqrt(a), (m, a, b)).astype(np.float32), rng.normal(0, 0.1, (m, b)).astype(np.float32))
                for a, b in zip(widths[:-1], widths[1:])]

    stats = Stats(*(x.astype(np.float32) for x in (rng.normal(0, 0.1, (m, 12)), rng.uniform(0.5, 1.5, (m, 12)),
                                                   rng.normal(0, 0.2, (m, 6)), rng.uniform(0.05, 0.15, (m, 6)))))
    settings, _ = settings_from_dvrk(arm.gc_controller)
    path = export_ensemble(tmp_path / "ens.npz", DualNet(net(), net()), stats, (True,) * 6, arm.limits, settings)
    model = load_model(path)
    k, n_pool = 12, 1500
    reference_seed = 21                         # the planner's --seed: its candidates' and its reference sample's
    valid = validation_roles(arm.splits[pick_splits(arm.splits)[0]])[0]
    src = pe.SimSource(arm.name, None, valid, {}, from_dvrk_json(arm.gc_json), {}, arm.limits, {}, None,
                       candidate_pool(arm.limits, n_pool, reference_seed))
    train = arm.splits["uniform/N4"]
    pp = pe.Prepared(src, PC, None, None, None, {})
    members = SimpleNamespace(params=model.params, stats=model.stats, stop_epoch=np.zeros(m))
    monkeypatch.setattr(training, "bootstrap_members", lambda *a, **kw: (members, {}))
    got = pe.plan_round(pp, pe.Rows(train, None), src.theta, k, [3], reference_seed)
    res = plan_poses.run(plan_poses.PlanConfig(arm_dir=arm_dir, model=path, k=k, pool=n_pool, seed=reference_seed),
                         tmp_path / "p")
    assert res["criterion"] == "integrated variance reduction" and res["model"]["gap_teacher"] == "the arm's gc json"
    q, u = np.asarray(got["q"]), np.asarray(got["u"])
    visit = approach_path(q, u, arm.limits)
    np.testing.assert_allclose(np.radians(res["q_deg"]), visit.q, atol=1e-6)
    assert res["u_chosen"] == u[visit.order].astype(int).tolist()
    assert len(np.unique(q, axis=0)) == k and got["kinds"] == {"ivr": 9, "fill": 3}


def test_the_study_draws_every_key_from_a_stream_of_its_own():
    """The twin's data, the rows' noise and the planner's seeds of different seeds, replicates,
    rounds and teachers never share a key (seed 2's twin data is not seed 0's random-row noise,
    as it was with seed + k)."""
    keys = [stream_key(s, GRID_STREAM) for s in range(4)]
    keys += [stream_key(s, name, r) for s in range(4) for name in (RANDOM_NOISE, FILL_NOISE) for r in range(3)]
    keys += [stream_key(s, PLANNED_NOISE, r, k) for s in range(4) for r in range(3) for k in range(3)]
    data = {tuple(np.asarray(jax.random.key_data(k)).tolist()) for k in keys}
    assert len(data) == len(keys)
    seeds = [pe.round_seeds(s, r, b, t) for s in range(3) for r in range(3) for b in (32, 64) for t in pe.TEACHERS]
    assert len({tuple(b) for b, _ in seeds}) == len({ref for _, ref in seeds}) == len(seeds)
