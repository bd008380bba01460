"""Dirty recordings end to end: on a synthetic arm whose training split carries a
spike, the default exclusion keeps PKD within 1 point of the clean run, keeping the rows
(--keep-outliers) does not, and the validation-chosen row then falls back to the teacher.
(The same on corrupted copies of a real arm, 3 seeds: sweeps/dirty_data.py, docs/real-arms.md.)"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.io as sio

from pkd_jax.recordings.dfnn4gcc import load_arm_dir
from pkd_jax.studies import real_arm as realstudy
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
