"""The simulated study's building blocks and end-to-end smoke runs of the sweep scripts."""
from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.sampling import make_limits, sample_q, sample_u
from pkd_jax.core.types import Samples
from pkd_jax.experiment.protocols import PKD_PAPER
from pkd_jax.studies.data_efficiency import StudyConfig, n_valid, stack_runs
from pkd_jax.teacher.bias import avg_rrmse, perturb, teacher_of_bias
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_predict

LIM = make_limits([-40, -14, -34, -80, -85, -40], [40, 45, 34, 190, 175, 40], (1, 2), -11, 41)


def _set(key, n):
    q = sample_q(key, n, LIM)
    u = sample_u(jax.random.fold_in(key, 1), n, 6)
    return Samples(q, u, jnp.sin(q) + u, jnp.ones((n,), jnp.float32))


def test_n_valid():
    assert [n_valid(t, 0.2, 10) for t in (10, 50, 100, 5000)] == [10, 10, 20, 1000]


def test_stack_runs_layout_masks_and_nesting():
    pools = [_set(jax.random.PRNGKey(s), 60) for s in range(2)]
    valids = [_set(jax.random.PRNGKey(10 + s), 12) for s in range(2)]
    sys_, val = stack_runs(pools, valids, (5, 60), 0.2, 3)
    assert sys_.q.shape == (4, 60, 6) and val.q.shape == (4, 12, 6)
    np.testing.assert_array_equal(np.asarray(sys_.mask.sum(1)), [5, 60, 5, 60])
    np.testing.assert_array_equal(np.asarray(val.mask.sum(1)), [3, 12, 3, 12])
    # run (seed 1, T^s 5) holds the first 5 rows of seed 1's pool: nested subsets
    np.testing.assert_array_equal(np.asarray(sys_.q[2, :5]), np.asarray(pools[1].q[:5]))
    np.testing.assert_array_equal(np.asarray(sys_.q[3]), np.asarray(pools[1].q))


def test_stack_runs_rejects_a_training_size_larger_than_the_pool():
    pools = [_set(jax.random.PRNGKey(0), 50)]
    with pytest.raises(ValueError, match="T\\^s = 100 is larger than the pool of seed 0 \\(50 samples\\)"):
        stack_runs(pools, pools, (10, 100), 0.2, 3)


def test_config_rejects_impossible_settings(capsys, sweep):
    """StudyConfig.validate makes every check of the command line (a Python caller gets them
    too); the script reports the same message as one line, exit 2."""
    bad = {"larger than the pool": dict(sizes=(10, 100), pool=50),
           "need 0 < --low-bias < --high-bias": dict(low_bias=60.0, high_bias=50.0),
           "--seeds must be >= 1, got 0": dict(seeds=0),
           "--choose-tp needs --beyond": dict(choose_tp=(100,)),
           "--choose-tp values must be in [1, --teacher-samples = 30000]": dict(beyond=True, choose_tp=(40000,)),
           "--chunk must be >= 0": dict(chunk=-1),
           "--group must be 'auto', 'all' or an integer >= 1, got '0'": dict(group="0"),
           "--group must be 'auto', 'all' or an integer >= 1, got 'two'": dict(group="two"),
           "cannot be combined with --group 2": dict(chunk=5, group=2),
           "--teacher-batch must be >= 0": dict(teacher_batch=-3),
           "unknown learner(s) ['PKD-val']": dict(learners=("PKD-val",)),
           "--sizes must be distinct": dict(sizes=(10, 10))}
    for msg, kw in bad.items():
        with pytest.raises(ValueError) as e:
            StudyConfig(**kw).validate()
        assert msg in str(e.value), (msg, str(e.value))
    from pkd_jax.experiment.cli import run_cli
    data_efficiency = sweep("data_efficiency")
    assert run_cli(data_efficiency.main, ["--out", "x", "--sizes", "10", "100", "--pool", "50"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "larger than the pool of 50 samples" in err[0]
    c = StudyConfig(group="all", teacher_batch=4096).validate()
    assert c.group is None and c.teacher_batch == 4096 and c.pool == 5000 and StudyConfig().validate().group == "auto"
    c = StudyConfig(sizes=(100, 10), chunk=0).validate()
    assert (c.sizes, c.pool, c.chunk) == ((10, 100), 100, None)


def test_teacher_of_bias_hits_the_target_and_zero_scale_is_identity():
    k = jax.random.PRNGKey(0)
    th = PTMParams(jax.random.normal(k, (10,)) * 0.05, jax.random.normal(jax.random.fold_in(k, 1), (6, 5)) * 0.02,
                   jax.random.normal(jax.random.fold_in(k, 2), (6, 5)) * 0.02)
    ref = _set(jax.random.PRNGKey(3), 2000)
    ref = ref._replace(tau=ptm_predict(th, ref.q, ref.u))
    same = perturb(th, 0.0, jax.random.PRNGKey(9))
    for a, b in zip(same, th):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert avg_rrmse(th, ref) < 1e-6
    th2, scale, got = teacher_of_bias(th, 0.25, ref, jax.random.PRNGKey(9))
    assert scale > 0 and abs(got - 0.25) < 1e-3 and abs(avg_rrmse(th2, ref) - got) < 1e-9


@pytest.mark.slow
def test_data_efficiency_smoke_and_resume(tmp_path, capsys, sweep):
    data_efficiency = sweep("data_efficiency")
    args = ["--out", str(tmp_path), "--seeds", "2", "--sizes", "5", "20", "--teacher-samples", "200",
            "--max-epochs", "5", "--test", "100", "--dense", "400"]
    res = data_efficiency.main(args)
    for name in ("low_bias", "high_bias"):
        t = res["teachers"][name]
        assert t["T_s"] == [5, 20]
        for m in ("PTM", "LfS", "PKD"):
            assert len(t[m]["avg_mean"]) == 2 and len(t[m]["avg_std"]) == 2
            assert all(np.isfinite(t[m]["avg_mean"]))
        assert (tmp_path / f"data_efficiency_{name}.png").stat().st_size > 0
    # the teachers' bias is calibrated on the dense set, not on the test set; on the twin (the
    # default arm) the best least-squares teacher is already worse than the low-bias target, so
    # that teacher stays unperturbed (scale 0)
    for name, target in (("low_bias", 9.0), ("high_bias", 50.0)):
        t = res["teachers"][name]["teacher"]
        assert t["calibrated_on"] == "dense"
        if t["scale"] > 0:
            assert abs(t["dense_avg_rrmse"] - target) < 0.01
            assert abs(res["teachers"][name]["PTM"]["avg_mean"][0] - target) < 0.25 * target
        else:
            assert t["dense_avg_rrmse"] >= target
    assert res["teachers"]["high_bias"]["teacher"]["scale"] > 0
    # the selected row is one of the candidates at every size, chosen by validation score
    sel = res["teachers"]["low_bias"]["selection"]
    assert set(sel["candidates"]) == {"PTM", "LfS", "PKD"}
    for j, m in enumerate(sel["chosen"]):
        assert sel["valid_avg_rrmse"][j] == min(v[j] for v in sel["valid_scores"].values())
        assert res["teachers"]["low_bias"]["selected"]["avg_mean"][j] == res["teachers"]["low_bias"][m]["avg_mean"][j]
    # LfS does not use the teacher: it is trained once and shared
    assert res["teachers"]["low_bias"]["LfS"] == res["teachers"]["high_bias"]["LfS"]
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["teachers"]["low_bias"]["PKD"]["avg_mean"] == res["teachers"]["low_bias"]["PKD"]["avg_mean"]
    assert (tmp_path / "results.csv").read_text().count("\n") == 2 + 2 * 4 * 2   # commit line, header, rows
    # a rerun reuses every finished cell
    capsys.readouterr()
    res2 = data_efficiency.main(args)
    assert capsys.readouterr().out.count("finished earlier") == 3
    assert res2["teachers"] == res["teachers"]


def _file_rrmse(m, s) -> float:
    q, u, tau = (np.asarray(x, np.float64) for x in (s.q, s.u, s.tau))
    pred = np.stack([np.where(ui > 0.5, *m.predict_both(qi)) for qi, ui in zip(q, u)])
    return 100 * np.sqrt(np.mean((pred - tau) ** 2, 0) / np.mean(tau ** 2, 0)).mean()


@pytest.mark.slow
def test_real_mtm_smoke(tmp_path, data_dir, sweep):
    res = sweep("real_arm").main(["--arm-dir", str(data_dir / "MTML_34863"), "--out", str(tmp_path), "--seeds", "2",
                                  "--max-epochs", "3", "--teacher-samples", "300", "--no-ablation", "--draws", "200",
                                  "--export", str(tmp_path / "model")])
    from pkd_jax.deploy.numpy_model import load_model
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    for split in ("N40", "N400"):
        for m in ("PTM", "LfS", "PKD"):
            r = res["rrmse"][split][m]
            assert len(r["per_joint_mean"]) == 6 and len(r["per_joint_std"]) == 6
            assert np.isfinite(r["avg_mean"]) and np.isfinite(r["avg_std"])
        assert (tmp_path / f"rrmse_{split}.png").is_file()
        iv = res["intervals"][split]
        for m in ("PTM", "LfS", "PKD"):   # the interval is around the row's own figure
            lo, hi = iv["rows"][m]["ci95"]
            assert lo <= res["rrmse"][split][m]["avg_mean"] <= hi
    assert abs(res["rrmse"]["N40"]["PTM"]["avg_mean"] - 30.9) < 0.1
    assert set(res["timing"]) == {"LfS", "PKD"}
    assert (tmp_path / "results.csv").is_file()
    # the exported file is the selected row's model, and says so
    chosen = res["selection"]["chosen"]
    m = load_model(tmp_path / "model" / "MTML_34863_selected.npz")
    assert m.meta["row"] == chosen and m.meta["selection_scores"] == res["selection"]["scores"]
    if chosen == "PTM":
        got = _file_rrmse(m, load_arm_dir(data_dir / "MTML_34863").splits["random/N40"])
        assert abs(got - res["rrmse"]["N40"]["PTM"]["avg_mean"]) < 0.05


REAL_BAD = [
    ("give --arm-dir, --recordings or --dvrk-session", dict(arm_dir=None)),
    ("--arm-dir and --recordings exclude each other", dict(recordings="arm.csv")),
    ("--dvrk-session trains on the session; --recordings cannot go with it",
     dict(arm_dir=None, recordings="arm.csv", dvrk_session="SESSION")),
    ("--mjcf and --limits-json go with --recordings", dict(mjcf="arm.xml")),
    ("--mjcf and --limits-json go with --recordings", dict(dvrk_session="SESSION", limits_json="limits.json")),
    ("--export-dvrk-json needs --export DIR", dict(export_dvrk_json=True)),
    ("--tool-json goes with --dvrk-session", dict(tool_json="gc-MTMR-1-Trust.json")),
    ("--seeds must be >= 1, got 0", dict(seeds=0)),
    ("--teacher-samples must be >= 1, got 0", dict(T_p=0)),
    ("--max-epochs must be >= 1, got -2", dict(max_epochs=-2)),
    ("--draws must be >= 100, got 99", dict(draws=99)),
    ("--choose-tp needs --beyond", dict(choose_tp=(100,))),
    ("--choose-tp values must be in [1, --teacher-samples = 2000], got [3000]", dict(beyond=True, T_p=2000, choose_tp=(3000,))),
    ("--chunk must be >= 0", dict(chunk=-1)),
    ("--group must be 'auto', 'all' or an integer >= 1, got 'two'", dict(group="two")),
    ("--chunk 5 drops members from one vmapped batch; it cannot be combined with --group 2", dict(chunk=5, group=2)),
    ("--teacher-batch must be >= 0", dict(teacher_batch=-3)),
    ("unknown learner(s) ['PKD-val']", dict(learners=("PKD-val",))),
]
"""Bad RealConfigs (changes of ``RealConfig(arm_dir="ARM")``) and the start of each message."""


def test_real_config_rejects_impossible_settings(capsys, sweep, tmp_path):
    """RealConfig.validate makes every check of the command line (a Python caller gets them
    too); run_on checks the settings of its Config before reading the data; the script and
    its former name report the same message as one line, exit 2."""
    from pkd_jax.experiment.cli import run_cli
    from pkd_jax.studies import real_arm
    for msg, kw in REAL_BAD:
        with pytest.raises(ValueError) as e:
            real_arm.RealConfig(**{"arm_dir": "ARM", **kw}).validate()
        assert str(e.value).startswith(msg), (msg, str(e.value))
    with pytest.raises(ValueError, match="--draws must be >= 100, got 99"):
        real_arm.run_on(tmp_path / "no_arm", real_arm.RealConfig(draws=99), tmp_path / "out")
    with pytest.raises(ValueError, match="give --arm-dir, --recordings or --dvrk-session"):
        real_arm.run(real_arm.RealConfig.quick(), tmp_path / "out")
    for script, args, needle in [("real_arm", ["--arm-dir", "A", "--recordings", "r.csv"], "--arm-dir and --recordings exclude"),
                                 ("real_arm", ["--arm-dir", "A", "--draws", "99"], "--draws must be >= 100, got 99"),
                                 ("real_mtm", ["--arm-dir", "A", "--mjcf", "m.xml"], "--mjcf and --limits-json go with")]:
        assert run_cli(sweep(script).main, ["--out", str(tmp_path / "out"), *args]) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and f": error: {needle}" in err[0], err
    assert not (tmp_path / "out").exists()
    c = real_arm.RealConfig(chunk=0, group="all", learners=["LfS"]).checked_settings()   # no source needed
    assert (c.chunk, c.group, c.learners) == (None, None, ("LfS",))


def test_the_real_arm_command_line_builds_the_python_config(sweep, monkeypatch):
    """The script (and its former name) hands run the Config a Python caller builds: the
    defaults of the paper's study, the quick preset, and every option set."""
    from pkd_jax.studies import real_arm
    seen = []
    fake = lambda cfg, out, recompute=False, argv=None: seen.append((cfg, out, recompute))  # noqa: E731
    monkeypatch.setattr(sweep("real_arm"), "run", fake)
    monkeypatch.setattr(real_arm, "run", fake)

    def cli(*args, script="real_arm"):
        sweep(script).main(["--out", "OUT", *args])
        return seen.pop()[0]

    d = cli("--arm-dir", "ARM")
    assert d == real_arm.RealConfig(arm_dir="ARM").validate()
    assert (d.arm_dir, d.seeds, d.T_p, d.max_epochs, d.ablation, d.draws, d.group) == (Path("ARM"), 10, 30000, 2000,
                                                                                       True, 2000, "auto")
    q = cli("--quick", "--arm-dir", "ARM")
    assert q == real_arm.RealConfig.quick(arm_dir="ARM").validate()
    assert (q.seeds, q.T_p, q.max_epochs, q.ablation) == (2, 2000, 150, False)
    args = ["--recordings", "arm.csv", "--mjcf", "arm.xml", "--limits-json", "limits.json", "--seeds", "3",
            "--teacher-samples", "500", "--max-epochs", "7", "--no-ablation", "--export", "models", "--beyond",
            "--keep-outliers", "--learners", "LfS", "PKD", "--draws", "300", "--chunk", "0", "--group", "all",
            "--teacher-batch", "64", "--choose-tp", "100", "200"]
    py = real_arm.RealConfig(recordings="arm.csv", mjcf="arm.xml", limits_json="limits.json", seeds=3, T_p=500,
                             max_epochs=7, ablation=False, export="models", beyond=True, keep_outliers=True,
                             learners=("LfS", "PKD"), draws=300, chunk=0, group="all", teacher_batch=64,
                             choose_tp=(100, 200)).validate()
    assert cli(*args) == cli(*args, script="real_mtm") == py
    assert (py.recordings, py.chunk, py.group) == (Path("arm.csv"), None, None)
    s = cli("--dvrk-session", "SESSION", "--arm-dir", "ARM", "--export", "models", "--export-dvrk-json", "--group", "3")
    assert s == real_arm.RealConfig(dvrk_session="SESSION", arm_dir="ARM", export="models", export_dvrk_json=True,
                                    group=3).validate()
    assert cli("--dvrk-recording", "SESSION", "--arm-dir", "ARM", "--export", "models", "--export-dvrk-json",
               "--group", "3") == s                                        # the flag's other name
    t = cli("--dvrk-session", "SESSION", "--tool-json", "gc-MTMR-1-Trust.json")
    assert t == real_arm.RealConfig(dvrk_session="SESSION", tool_json="gc-MTMR-1-Trust.json").validate()
    assert t.tool_json == Path("gc-MTMR-1-Trust.json")
    sweep("real_arm").main(["--out", "OUT", "--arm-dir", "ARM", "--recompute"])
    assert seen.pop()[1:] == ("OUT", True)


@pytest.mark.slow
def test_run_of_a_config_gives_the_rows_of_run_arm(tmp_path):
    """run(RealConfig(arm_dir=...)) and run_on(the folder, the same settings) give the same
    results.json rows (a synthetic arm, one seed, a few epochs of LfS)."""
    from pkd_jax.studies import real_arm
    from synthetic_arm import write_arm
    arm_dir = write_arm(tmp_path / "data")
    rc = real_arm.RealConfig(seeds=1, T_p=100, max_epochs=3, ablation=False, learners=("LfS",), draws=100)
    real_arm.run(rc._replace(arm_dir=arm_dir), tmp_path / "a")
    real_arm.run_on(arm_dir, rc, tmp_path / "b")
    a, b = (json.loads((tmp_path / k / "results.json").read_text()) for k in "ab")
    assert a["rrmse"] == b["rrmse"] and a["selection"] == b["selection"] and a["intervals"] == b["intervals"]
    assert set(a["rrmse"]["N40"]) == {"PTM", "LfS", "selected"}


@pytest.mark.slow
def test_the_exported_file_reproduces_each_kind_of_row(tmp_path, data_dir):
    """export_selected for an ensemble on the PTM (residual-ensemble), a per-seed row (PKD: its
    seed best on the early-stopping rows) and the PTM itself: the numpy file's test RRMSE equals
    the row's figure (ensemble, PTM) or that seed's (per-seed row)."""
    from pkd_jax.deploy.numpy_model import load_model
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    from pkd_jax.studies import real_arm
    arm = load_arm_dir(data_dir / "MTML_34863")
    rc = real_arm.RealConfig(seeds=2, T_p=300, max_epochs=3, ablation=False, beyond=True, chunk=None,
                             learners=("LfS", "PKD", "residual"), export=str(tmp_path / "model"), draws=200)
    st = real_arm.prepare(arm, rc)
    cells = real_arm.study_cells(st)
    done = {c.key: real_arm.train_cell(st, c.learner, c.spec, tmp_path) for c in cells}
    res = real_arm.assemble(st, cells, done, out=tmp_path)
    test = arm.splits["random/N40"]
    for row in ("residual-ensemble", "PTM", "PKD", real_arm.COMBINED):
        path = real_arm.export_selected(st, cells, done, tmp_path, row, res["selection"])
        m = load_model(path)
        got = _file_rrmse(m, test)
        if row == "PKD":
            seed = int(np.argmin(np.asarray(done["PKD"]["valid_rrmse_runs"])[:, 0]))
            pred = real_arm.row_predictions(st, cells, done, tmp_path, "PKD", "N40")[seed]
            want = 100 * np.sqrt(np.mean((pred - np.asarray(test.tau)) ** 2, 0) / np.mean(np.asarray(test.tau) ** 2, 0)).mean()
            assert m.members == 1 and abs(got - want) < 0.05
        else:
            assert abs(got - res["rrmse"]["N40"][row]["avg_mean"]) < 0.05
        if row == "PTM":   # the teacher's file as a gc json: chosen on the selection rows, never worse there
            ex = real_arm.export_dvrk(st, path, n_poses=3000, draws=200)
            sc, ch = ex["test_avg_rrmse"]["N40"], ex["choice"]
            assert abs(sc["selected_model"] - got) < 0.05 and abs(sc["dvrk_tool_json"] - got) < 0.05
            assert ch["final"]["select_avg_rrmse"] <= ch["tool"]["select_avg_rrmse"]
            assert ch["candidates"][0]["lam"] == "inf"          # the tool's json is a candidate
            written = json.loads(Path(ex["path"]).read_text())["pkd_jax"]
            assert written["row"] == "PTM" and written["choice"]["chosen"] == ch["chosen"]
            d = ex["intervals"]["N40"]["exported - tool"]
            assert d["value"] == pytest.approx(sc["exported_json"] - sc["dvrk_tool_json"], abs=2e-3)
    # test-informed but confirmed on independent arms: reported with both reasons, and candidates
    for row in ("residual", "residual-ensemble", "PKD+residual-ensemble"):
        rec = res["test_informed"][row]
        assert rec["test_informed"] is True and rec["candidate"] is True and "independent" in rec["confirmed"]
        assert row in res["selection"]["scores"] and row not in res["selection"]["fenced"]


@pytest.mark.slow
def test_data_efficiency_beyond_rows(tmp_path, sweep):
    data_efficiency = sweep("data_efficiency")
    res = data_efficiency.main(["--out", str(tmp_path), "--seeds", "2", "--sizes", "5", "20", "--teacher-samples",
                                "200", "--max-epochs", "4", "--test", "100", "--dense", "400", "--beyond",
                                "--learners", "LfS", "PKD", "residual"])
    t = res["teachers"]["low_bias"]
    for m in ("PKD-val", "ensemble", "residual", "residual-ensemble", "LfS-ensemble"):
        assert len(t[m]["avg_mean"]) == 2 and all(np.isfinite(t[m]["avg_mean"]))
    # one choice per seed and size, an index into the grid (entry 0 is the paper's schedule)
    choice = np.asarray(t["PKD_choice"])
    assert choice.shape == (2, 2) and choice.min() >= 0 and choice.max() < len(t["PKD_grid"])
    assert t["PKD_grid"][0] == PKD_PAPER
    # the residual rows are test-informed: reported on the fresh test set, not selected
    fresh = t["fresh_test"]
    assert set(fresh["test_informed"]) == {"residual", "residual-ensemble"}
    assert not set(fresh["test_informed"]) & set(t["selection"]["candidates"])
    assert all(np.isfinite(fresh["rows"]["residual"]["avg_mean"])) and fresh["rows"]["PKD"] != t["PKD"]
    # an ensemble of the seeds has one number per size and no spread
    assert t["ensemble"]["avg_std"] == [0.0, 0.0]


@pytest.mark.slow
def test_a_changed_data_file_recomputes_the_cells_and_says_why(tmp_path, capsys):
    """The real-arm study on a synthetic arm, resumed: with the same files every cell is reused;
    after one training file changes, every cell is recomputed and the progress line names the
    input; results.json lists the commits of its cells."""
    from pkd_jax.studies import real_arm
    from synthetic_arm import TRAIN, write_arm
    arm_dir = write_arm(tmp_path / "data")
    rc = real_arm.RealConfig(seeds=1, T_p=100, max_epochs=3, ablation=False, learners=("LfS",), draws=100)
    first = real_arm.run(rc._replace(arm_dir=arm_dir), tmp_path / "out")
    capsys.readouterr()
    again = real_arm.run_on(arm_dir, rc, tmp_path / "out")   # the cells of run(cfg) are run_on's
    assert "finished earlier" in capsys.readouterr().out
    assert not again["cell_commits"]["mixed"] and again["rrmse"] == first["rrmse"]
    import scipy.io as sio
    d = sio.loadmat(str(arm_dir / TRAIN))
    sio.savemat(str(arm_dir / TRAIN), {"input_mat": d["input_mat"], "output_mat": d["output_mat"] * 1.01})
    third = real_arm.run_on(arm_dir, rc, tmp_path / "out")
    out = capsys.readouterr().out
    assert "inputs changed: data" in out and "finished earlier" not in out
    assert third["rrmse"]["N40"]["LfS"] != again["rrmse"]["N40"]["LfS"]
