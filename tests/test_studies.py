"""The simulated study's building blocks and end-to-end smoke runs of the sweep scripts."""
from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.sampling import make_limits, sample_q, sample_u
from pkd_jax.experiment.protocols import PKD_PAPER, PKD_REF
from pkd_jax.studies.data_efficiency import n_valid, stack_runs
from pkd_jax.teacher.bias import avg_rrmse, perturb, teacher_of_bias
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_predict
from pkd_jax.core.types import Samples
from conftest import REPO

sys.path.insert(0, str(REPO / "sweeps"))
import data_efficiency  # noqa: E402
import real_mtm  # noqa: E402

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


def test_cli_rejects_impossible_configs(capsys):
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--sizes", "10", "100", "--pool", "50"])
    assert "larger than the pool" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--low-bias", "60", "--high-bias", "50"])
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--seeds", "0"])
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--choose-tp", "100"])
    assert "--choose-tp needs --beyond" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--beyond", "--choose-tp", "40000"])
    assert "--choose-tp values must be in [1, --teacher-samples = 30000]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--chunk", "-1"])
    assert "--chunk must be >= 0" in capsys.readouterr().err
    for bad in ("0", "two"):
        with pytest.raises(SystemExit):
            data_efficiency.parse(["--out", "x", "--group", bad])
        assert f"--group must be 'auto', 'all' or an integer >= 1, got '{bad}'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--chunk", "5", "--group", "2"])
    assert "cannot be combined with --group 2" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        data_efficiency.parse(["--out", "x", "--teacher-batch", "-3"])
    assert "--teacher-batch must be >= 0" in capsys.readouterr().err
    a = data_efficiency.parse(["--out", "x", "--group", "all", "--teacher-batch", "4096"])
    assert a.group is None and data_efficiency.study_config(a).teacher_batch == 4096
    assert data_efficiency.parse(["--out", "x"]).group == "auto"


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


def test_data_efficiency_smoke_and_resume(tmp_path, capsys):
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
    # the teachers' bias is calibrated on the dense set, not on the test set
    for name, target in (("low_bias", 9.0), ("high_bias", 50.0)):
        assert res["teachers"][name]["teacher"]["calibrated_on"] == "dense"
        assert abs(res["teachers"][name]["teacher"]["dense_avg_rrmse"] - target) < 0.01
        assert abs(res["teachers"][name]["PTM"]["avg_mean"][0] - target) < 0.25 * target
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


def test_real_mtm_smoke(tmp_path, data_dir):
    res = real_mtm.main(["--arm-dir", str(data_dir / "MTML_34863"), "--out", str(tmp_path), "--seeds", "2",
                         "--max-epochs", "3", "--teacher-samples", "300", "--no-ablation",
                         "--export", str(tmp_path / "model")])
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    from pkd_jax.deploy.export import load_model
    m = load_model(tmp_path / "model" / "MTML_34863_PKD.npz")
    q = np.asarray(load_arm_dir(data_dir / "MTML_34863").splits["random/N40"].q[0], np.float64)
    tp, tn = m.predict_both(q)
    assert tp.shape == (6,) and np.all(np.isfinite(tp)) and np.all(np.isfinite(tn))
    for split in ("N40", "N400"):
        for m in ("PTM", "LfS", "PKD"):
            r = res["rrmse"][split][m]
            assert len(r["per_joint_mean"]) == 6 and len(r["per_joint_std"]) == 6
            assert np.isfinite(r["avg_mean"]) and np.isfinite(r["avg_std"])
        assert (tmp_path / f"rrmse_{split}.png").is_file()
    assert abs(res["rrmse"]["N40"]["PTM"]["avg_mean"] - 30.9) < 0.1
    assert set(res["timing"]) == {"LfS", "PKD"}
    assert (tmp_path / "results.csv").is_file()


def test_real_mtm_exports_the_residual_ensemble(tmp_path, data_dir):
    """--beyond --export: the residual-ensemble file reproduces the results' residual-ensemble row."""
    res = real_mtm.main(["--arm-dir", str(data_dir / "MTML_34863"), "--out", str(tmp_path), "--seeds", "2",
                         "--max-epochs", "3", "--teacher-samples", "300", "--no-ablation", "--beyond",
                         "--choose-tp", "150", "--export", str(tmp_path / "model"), "--learners", "LfS", "PKD", "residual"])
    # --choose-tp crosses the 5 schedules with T^p 300 and 150; choices index that grid
    grid = res["config"]["beyond_grid"]
    assert len(grid) == 10 and grid[0] == PKD_REF and grid[5] == {**PKD_REF, "T_p": 150}
    assert max(max(c["PKD-val"]) for c in res["choices"].values()) < 10
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    from pkd_jax.deploy.export import load_model
    m = load_model(tmp_path / "model" / "MTML_34863_residual-ensemble.npz")
    assert m.members == 2 and m.ptm is not None and m.meta["method"] == "residual-ensemble"
    test = load_arm_dir(data_dir / "MTML_34863").splits["random/N40"]
    q, u, tau = (np.asarray(x, np.float64) for x in (test.q, test.u, test.tau))
    pred = np.stack([np.where(ui > 0.5, *m.predict_both(qi)) for qi, ui in zip(q, u)])
    got = 100 * np.sqrt(np.mean((pred - tau) ** 2, 0) / np.mean(tau ** 2, 0)).mean()
    assert abs(got - res["rrmse"]["N40"]["residual-ensemble"]["avg_mean"]) < 0.05
    # the PKD + residual combination is the mean of the two ensembles' mean predictions
    cells = {n: json.loads((tmp_path / "cells" / f"{n}.json").read_text()) for n in ("PKD", "residual")}
    cells = {n: c.get("cell", c) for n, c in cells.items()}
    both = 0.5 * (np.asarray(cells["PKD"]["ens_pred"]["N40"]) + np.asarray(cells["residual"]["ens_pred"]["N40"]))
    want = 100 * np.sqrt(np.mean((both - tau) ** 2, 0) / np.mean(tau ** 2, 0)).mean()
    assert abs(want - res["rrmse"]["N40"]["PKD+residual-ensemble"]["avg_mean"]) < 0.01


def test_data_efficiency_beyond_rows(tmp_path):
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
    # an ensemble of the seeds has one number per size and no spread
    assert t["ensemble"]["avg_std"] == [0.0, 0.0]
