"""Dirty recordings end to end: on a synthetic arm whose training split carries a
spike, the default exclusion keeps PKD within 1 point of the clean run, keeping the rows
(--keep-outliers) does not, and the validation-chosen row then falls back to the teacher.
(The same on corrupted copies of a real arm, 3 seeds: sweeps/dirty_data.py, docs/real-arms.md.)
The study's Config: its checks, the command line's equivalence, and the runs it hands the
real-arm study."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.io as sio

from pkd_jax.experiment.cli import run_cli
from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.studies import real_arm as realstudy
from pkd_jax.studies.real_arm import dirty_data
from pkd_jax.studies.real_arm.dirty_data import DirtyConfig
from synthetic_arm import TRAIN, write_arm

SPIKE_ROWS = np.arange(5, 1458, 47)[:31]   # 31 rows spread over the grid


def _study(arm_dir, keep: bool) -> dict:
    rc = realstudy.RealConfig(seeds=1, T_p=1000, max_epochs=150, ablation=False, beyond=False, chunk=None,
                              keep_outliers=keep)
    st = realstudy.prepare(load_arm_dir(arm_dir), rc)
    cells = [c for c in realstudy.study_cells(st) if c[0] == "PKD"]   # PKD and the PTM: enough here
    done = {k: realstudy.train_cell(st, ln, spec, arm_dir) for k, ln, spec, _ in cells}
    return realstudy.assemble(st, cells, done)


@pytest.mark.slow
def test_exclusion_keeps_pkd_near_the_clean_run_and_keeping_the_rows_does_not(tmp_path):
    clean_dir = write_arm(tmp_path / "clean", per_joint=3, sizes=(160, 40, 400))
    dirty_dir = write_arm(tmp_path / "dirty", per_joint=3, sizes=(160, 40, 400))
    d = sio.loadmat(str(dirty_dir / TRAIN))
    y = d["output_mat"].copy()
    y[SPIKE_ROWS, 4] = 59.5                       # joint 5 reads 59.5 N m in 31 of 1458 rows
    sio.savemat(str(dirty_dir / TRAIN), {"input_mat": d["input_mat"], "output_mat": y})

    clean, excluded, kept = _study(clean_dir, False), _study(dirty_dir, False), _study(dirty_dir, True)
    rows = excluded["data_quality"]["splits"]["uniform/N4"]["joints"]["5"]
    assert set(rows) >= {"outlier"} and rows["outlier"]["rows"] == SPIKE_ROWS.tolist()
    assert excluded["data_quality"]["excluded_from_training"] and not kept["data_quality"]["excluded_from_training"]
    pkd = {k: r["rrmse"]["N400"]["PKD"]["avg_mean"] for k, r in (("clean", clean), ("excl", excluded), ("kept", kept))}
    assert abs(pkd["excl"] - pkd["clean"]) < 1.0, pkd
    assert pkd["kept"] > pkd["clean"] + 1.0, pkd        # measured: clean 11.4, excluded 11.7, kept 14.6
    # never worse than the teacher: kept, the damaged learners lose on validation too
    assert kept["selection"]["chosen"] == "PTM"
    assert kept["rrmse"]["N400"]["selected"] == kept["rrmse"]["N400"]["PTM"]


def test_config_rejects_impossible_settings(tmp_path, capsys, sweep):
    """DirtyConfig.validate makes the command line's checks; the script says the same in one
    line, exit 2."""
    bad = {"give --arm-dir": dict(), "--seeds must be >= 1, got 0": dict(arm_dir="a", seeds=0),
           "--teacher-samples must be >= 1, got 0": dict(arm_dir="a", T_p=0),
           "--max-epochs must be >= 1, got -2": dict(arm_dir="a", max_epochs=-2)}
    for msg, kw in bad.items():
        with pytest.raises(ValueError) as e:
            DirtyConfig(**kw).validate()
        assert str(e.value) == msg
    assert DirtyConfig(arm_dir=tmp_path).validate().arm_dir == str(tmp_path)
    script = sweep("dirty_data")
    for args, msg in (([], "give --arm-dir"), (["--arm-dir", "a", "--teacher-samples", "0"],
                                                 "--teacher-samples must be >= 1, got 0"),
                      (["--arm-dir", str(tmp_path)], f"{tmp_path}: no {dirty_data.TRAIN}")):
        capsys.readouterr()
        assert run_cli(script.main, ["--out", str(tmp_path / "o"), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"error: {msg}" in err[0], err
    assert not (tmp_path / "o").exists()


def test_the_command_line_builds_the_config_of_python(sweep, monkeypatch):
    script = sweep("dirty_data")
    seen = []
    monkeypatch.setattr(script, "run", lambda cfg, out, *, recompute=False, argv=None: seen.append(
        (cfg, out, recompute, argv)))
    script.main(["--out", "o", "--arm-dir", "arm"])
    assert seen[-1] == (DirtyConfig(arm_dir="arm"), "o", False, ["--out", "o", "--arm-dir", "arm"])
    assert seen[-1][0][:3] == (3, 10000, 2000)
    script.main(["--out", "o", "--arm-dir", "arm", "--quick", "--max-epochs", "40", "--recompute"])
    assert seen[-1][:3] == (DirtyConfig.quick(arm_dir="arm", max_epochs=40), "o", True)
    assert DirtyConfig.quick()[:3] == (1, 1000, 150)
    script.main(["--out", "o", "--arm-dir", "arm", "--seeds", "2", "--teacher-samples", "300"])
    assert seen[-1][0] == DirtyConfig(seeds=2, T_p=300, arm_dir="arm")


def test_run_hands_the_real_arm_study_every_copy(tmp_path, monkeypatch):
    """run(): the clean arm and the three corrupted copies with default exclusion, the copies also
    with the flagged rows kept, each with the Config's settings; the summary reads their results."""
    arm = write_arm(tmp_path / "data", per_joint=4, sizes=(40,))      # the 8192-row grid of the recipe
    calls = []

    def run_on(a, rc, out, argv=None, recompute=False):
        calls.append((a, rc, out, argv, recompute))
        return {"rrmse": {"N40": {"PKD": {"avg_mean": 10.0 + len(calls)}}}, "selection": {"chosen": "PKD"},
                "data_quality": {"splits": {"uniform/N4": {"flagged_rows": 2 * len(calls)}},
                                 "excluded_from_training": not rc.keep_outliers}}

    monkeypatch.setattr(dirty_data, "run_on", run_on)   # where the dirty-data study looks it up
    out = tmp_path / "out"
    r = dirty_data.run(DirtyConfig.quick(arm_dir=arm), out, recompute=True, argv=["a"])
    names = ["clean", "spike", "spike, kept", "stuck", "stuck, kept", "both", "both, kept"]
    assert list(r["runs"]) == names
    for (a, rc, o, argv, rec), name in zip(calls, names):
        copy = arm if name == "clean" else out / "data" / name.split(",")[0] / arm.name
        assert (a, o, argv, rec) == (copy, out / name.replace(", ", "_"), ["a"], True)
        assert (rc.seeds, rc.T_p, rc.max_epochs, rc.ablation, rc.keep_outliers) == (1, 1000, 150, False, "kept" in name)
    assert r["runs"]["stuck"] == {"rrmse": {"N40": {"PKD": 14.0}}, "selected": "PKD", "flagged_train_rows": 8,
                                  "excluded": True}
    assert r["config"] == {"arm_dir": str(arm), "seeds": 1, "T_p": 1000, "max_epochs": 150}
    y = sio.loadmat(str(out / "data" / "both" / arm.name / TRAIN))["output_mat"]
    assert (y[list(dirty_data.SPIKE_ROWS), 4] == 59.5).all() and (y[list(dirty_data.BLOCK), 3] == 0.53).all()
