"""The benchmark and profile scripts (sweeps/benchmark.py, profile_cell.py, latency.py): their
checks of the command line, and the keys of the JSON files and tables they write."""
import json

import pytest

from pkd_jax.deploy import controller
from pkd_jax.deploy.latency import random_ensembles, random_model_file
from pkd_jax.deploy.numpy_model import load_model


def _printed(capsys) -> list[str]:
    """The lines a script printed, without its timestamped progress lines."""
    return [ln for ln in capsys.readouterr().out.splitlines() if not ln.startswith("[")]


def test_benchmark_rejects_a_bad_group_before_any_work(sweep, tmp_path):
    with pytest.raises(ValueError, match=r"--group must be 'auto', 'all' or an integer >= 1, got '0'"):
        sweep("benchmark").main(["--out", str(tmp_path), "--group", "0"])
    assert not (tmp_path / "benchmark.json").exists()


@pytest.mark.parametrize("script,args,needle", [
    ("latency", ["--calls", "5"], "--calls must be >= 10 and --warmup >= 1"),
    ("profile_cell", ["--epochs", "0", "--out", "x"], "--epochs must be >= 1 and --members >= 2"),
    ("profile_cell", [], "--out is required"),
])
def test_option_checks_exit_2_naming_the_option(sweep, tmp_path, capsys, script, args, needle):
    args = ["--out", str(tmp_path)] + args if script == "latency" else args
    with pytest.raises(SystemExit) as e:
        sweep(script).main(args)
    assert e.value.code == 2 and needle in capsys.readouterr().err.strip().splitlines()[-1]


def test_latency_rejects_an_ensemble_model(sweep, tmp_path, capsys):
    settings, _ = controller.settings_from_dvrk(None)
    m = load_model(random_model_file(tmp_path / "one.npz", settings))
    random_ensembles(tmp_path, m, settings)
    with pytest.raises(SystemExit) as e:
        sweep("latency").main(["--out", str(tmp_path / "out"), "--model", str(tmp_path / "ens.npz")])
    assert e.value.code == 2 and "an ensemble / residual file" in capsys.readouterr().err


@pytest.mark.slow
def test_latency_writes_its_rows(sweep, tmp_path, capsys):
    res = sweep("latency").main(["--out", str(tmp_path), "--calls", "10", "--warmup", "1"])
    saved = json.loads((tmp_path / "latency.json").read_text())
    assert list(saved) == ["rows", "numpy_vs_jax_max_abs_diff_Nm", "model", "device", "backend", "machine",
                           "controller_defaulted", "target_us", "period_us"]
    assert len(saved["rows"]) == 9 and saved["numpy_vs_jax_max_abs_diff_Nm"] < 1e-4
    assert saved["model"] == "random init" and saved["period_us"] == pytest.approx(2000.0)
    assert res["rows"] == saved["rows"]
    out = _printed(capsys)
    assert out[0].split() == ["predictor", "(one", "sample)", "median", "us", "p10", "us", "p99", "us"]
    assert len(out) == 11 and out[-1].startswith("max |numpy - jax| command:")


@pytest.mark.slow
def test_profile_eval_only_writes_the_evaluation(sweep, tmp_path, capsys):
    sweep("profile_cell").main(["--out", str(tmp_path), "--members", "2", "--eval-only"])
    saved = json.loads((tmp_path / "profile.json").read_text())
    assert list(saved) == ["provenance", "members", "epochs", "sys_rows", "teacher_samples", "modes", "evaluation"]
    assert list(saved["evaluation"]) == ["members", "rows", "predict_runs_ms", "vmapped_ms", "max_abs_difference"]
    assert saved["evaluation"]["members"] == 2 and saved["evaluation"]["rows"] == 20000
    assert _printed(capsys)[0].startswith("evaluation, 2 members x 20000 rows: predict_runs ")


@pytest.mark.slow
def test_benchmark_gravity_only(sweep, tmp_path, capsys):
    sweep("benchmark").main(["--out", str(tmp_path), "--skip-training", "--batches", "16", "--mujoco-configs", "10"])
    saved = json.loads((tmp_path / "benchmark.json").read_text())
    assert list(saved) == ["device", "backend", "gravity"]
    (row,) = saved["gravity"]
    assert list(row) == ["batch", "mjx_per_s", "dh_jax_per_s", "mujoco_cpu_per_s", "mujoco_configs_timed"]
    assert (row["batch"], row["mujoco_configs_timed"]) == (16, 10)
    out = _printed(capsys)
    assert out[0].startswith("device: ") and len(out) == 3
    assert out[1].split() == ["batch", "MJX", "cfg/s", "DH-JAX", "cfg/s", "mujoco", "cfg/s"]
