"""The sweeps' command-line conventions: a user error is one line ``<prog>: error: ...`` on
stderr with exit status 2 (no traceback); a corrupt cell file is reported and recomputed."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import REPO
from pkd_jax.experiment.cli import run_cli
from pkd_jax.experiment.store import CellStore, run_cells


def _run(*args):
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("script,args,needle", [
    ("sweeps/real_arm.py", ["--arm-dir", "no/such/arm", "--out", "{out}"], "no 'real/' folder"),
    ("sweeps/real_arm.py", ["--arm-dir", "{bad}", "--out", "{out}"], "split 'uniform/N4' is missing"),
    ("sweeps/real_arm.py", ["--dvrk-session", "{bad}", "--out", "{out}"], "dataCollection_info.json: not found"),
    ("sweeps/real_arm.py", ["--out", "{out}"], "give --arm-dir, --recordings or --dvrk-session"),
    ("sweeps/real_mtm.py", ["--arm-dir", "{bad}", "--out", "{out}"], "split 'uniform/N4' is missing"),
    ("sweeps/data_efficiency.py", ["--out", "{out}", "--seeds", "0"], "--seeds must be >= 1"),
    ("sweeps/drift.py", ["--out", "{out}", "--physics-dt", "0.003"], "--physics-dt must divide the 2 ms control period"),
    ("sweeps/drift_study.py", ["--out", "{out}", "--test", "0"], "--bias-set must be >= 1, got 0"),
    ("sweeps/pose_efficiency.py", ["--out", "{out}", "--arms", "MTML_1", "--data-dir", "{bad}"], "--arms MTML_1: no folder"),
    ("sweeps/pose_efficiency.py", ["--out", "{out}", "--real-results", "MTML_1"], "--real-results 'MTML_1': expected ARM=FILE"),
    ("sweeps/direction_gap.py", ["{bad}"], "dataCollection_info.json: not found, nor data_collection.json"),
    ("sweeps/dirty_data.py", ["--out", "{out}"], "give --arm-dir"),
    ("sweeps/dirty_data.py", ["--out", "{out}", "--arm-dir", "{bad}"], "the dirty-data recipe needs the 8192-row grid"),
    ("sweeps/twin.py", ["--out", "{out}", "--data", "{bad}"], "no arm folder (<ARM>_<SN>/real/)"),
    ("sweeps/twin.py", ["--out", "{out}", "--teacher-samples", "0"], "--data is required"),
    ("sweeps/calibrate_sim.py", ["--out", "{out}", "--data", "{bad}", "--sim", "robot"], "--sim 'robot' is not a simulated arm"),
    ("sweeps/benchmark.py", ["--out", "{out}", "--group", "none"], "--group must be 'auto', 'all' or an integer >= 1"),
    ("sweeps/latency.py", ["--out", "{out}", "--warmup", "0"], "--calls must be >= 10 and --warmup >= 1"),
    ("sweeps/profile_cell.py", ["--out", "{out}", "--members", "1"], "--epochs must be >= 1 and --members >= 2"),
    ("sweeps/plan_poses.py", ["--out", "{out}"], "one of the arguments --arm-dir --limits-json is required"),
    ("sweeps/plan_poses.py", ["--out", "{out}", "--limits-json", "{bad}/x.json", "--k", "0"], "--k must be >= 1, got 0"),
    ("sweeps/plan_poses.py", ["--out", "{out}", "--limits-json", "{bad}/none.json"], "limits config not found"),
])
def test_a_user_error_is_one_line_and_exit_2(tmp_path, script, args, needle):
    (tmp_path / "bad" / "real").mkdir(parents=True)
    args = [a.format(out=tmp_path / "out", bad=tmp_path / "bad") for a in args]
    r = _run(script, *args)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert "Traceback" not in r.stderr
    assert lines[-1].startswith(f"{script.split('/')[-1]}: error: ") and needle in lines[-1]


def test_run_cli_maps_user_errors_to_exit_2_and_lets_bugs_through(capsys):
    def bad_path(argv):
        raise FileNotFoundError("data file not found: x.mat")

    assert run_cli(bad_path, []) == 2
    assert capsys.readouterr().err.strip().endswith("error: data file not found: x.mat")
    assert run_cli(lambda argv: None, []) == 0

    def bug(argv):
        raise KeyError("a bug, not a user error")

    with pytest.raises(KeyError):
        run_cli(bug, [])


def test_a_corrupt_or_truncated_cell_is_reported_and_recomputed(tmp_path, capsys):
    store = CellStore(tmp_path)
    calls = []

    def compute(key):
        calls.append(key)
        return {"value": len(calls)}

    first = run_cells(store, [("a", {"x": 1}), ("b", {"x": 2})], compute)
    assert calls == ["a", "b"] and first["a"]["value"] == 1 and "provenance" in first["a"]
    text = store.path("a").read_text()
    store.path("a").write_text(text[: len(text) // 2])          # a killed write
    store.path("b").write_text(json.dumps([1, 2, 3]))           # not a cell
    capsys.readouterr()
    again = run_cells(store, [("a", {"x": 1}), ("b", {"x": 2})], compute)
    out = capsys.readouterr().out
    assert calls == ["a", "b", "a", "b"]
    assert out.count("is corrupt") == 2 and "recomputing" in out
    assert again["a"]["value"] == 3 and again["b"]["value"] == 4
    # a finished, readable cell is reused; another configuration is recomputed
    run_cells(store, [("a", {"x": 1}), ("b", {"x": 3})], compute)
    assert calls == ["a", "b", "a", "b", "b"]
