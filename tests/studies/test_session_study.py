"""The real-arm study trained on a dVRK tool session (``RealConfig(dvrk_session=...)``): the
selection sees the session's held-out sweeps only, the exported json is chosen on them, a
session of another arm than the arm folder is refused."""
import json

import numpy as np
import pytest
import scipy.io as sio

from pkd_jax.recordings import dvrk_session as D
from pkd_jax.studies import real_arm
from synthetic_session import write_session

CFG = real_arm.RealConfig(seeds=2, T_p=200, max_epochs=12, ablation=False, learners=("LfS", "PKD"), draws=200)


def gc_json(path, seed=0):
    """A gc json with MLSE4POL parameters (40 per direction, theta_g shared) and safe limits."""
    r = np.random.default_rng(seed)
    g = r.normal(0, 0.01, 10)
    pos, neg = (np.concatenate([g, r.normal(0, 0.01, 30)]) for _ in range(2))
    path.write_text(json.dumps({"version": "1.0", "GC_controller": {"gc_dynamic_params_pos": pos.tolist(),
                                                                    "gc_dynamic_params_neg": neg.tolist(),
                                                                    "beta_vel_amplitude": [2, 2, 2, 2, 10, 6, 2],
                                                                    "safe_upper_torque_limit": [1.0] * 7,
                                                                    "safe_lower_torque_limit": [-1.0] * 7},
                                "lse": {"std_filter": 0.3, **{f"joint{k}": {"fit_method": "4POL"} for k in range(1, 7)}}}))


@pytest.fixture
def session(tmp_path):
    path, _ = write_session(tmp_path, per_direction=5)
    gc_json(path / "gc-MTMR-12345.json")
    return path


def scramble_test_sweeps(path):
    """New torques in every file of the held-out test sweeps (index 0 of each (joint, direction))."""
    s = D.read_session(path)
    seen, r = {}, np.random.default_rng(7)
    for rel, j, u, *_ in s.files:
        k = seen.get((j, u), 0)
        seen[(j, u)] = k + 1
        if k % 5 == 0:
            d = {a: b for a, b in sio.loadmat(str(path / rel)).items() if not a.startswith("__")}
            d["desired_effort"] = d["desired_effort"] + r.normal(0, 2.0, d["desired_effort"].shape)
            sio.savemat(str(path / rel), d)


@pytest.mark.slow
def test_the_session_study_chooses_on_held_out_sweeps_only(session, tmp_path):
    cfg = CFG._replace(dvrk_session=session, export=str(tmp_path / "models"), export_dvrk_json=True)
    a = real_arm.run(cfg, tmp_path / "out_a")
    assert list(a["rrmse"]) == ["session-test"]
    assert set(a["rrmse_rest"]["session-test"]) == set(a["rrmse"]["session-test"])   # every row at rest too
    assert set(a["selection"]["scores_rest"]) == set(a["selection"]["scores"])
    assert "session/select" in a["selection"]["rule"]
    assert a["selection"]["select_avg_rrmse"] == min(a["selection"]["scores"].values())
    ex = a["exported_dvrk_json"]
    assert ex["choice"]["final"]["select_avg_rrmse"] <= ex["choice"]["tool"]["select_avg_rrmse"]
    assert ex["path"].endswith("gc-MTMR-12345.json")
    # 12 selection rows (whole held-out sweeps), fewer than 40: the tool's json unchanged, limits too
    assert ex["choice"]["n_select_rows"] == 12 and "fewer than 40" in ex["choice"]["note"]
    assert ex["safe_limits"]["lower"] == [-1.0] * 6 and ex["safe_limits"]["upper"] == [1.0] * 6
    tool, out = (json.loads(p.read_text())["GC_controller"] for p in (session / "gc-MTMR-12345.json",
                                                                      tmp_path / "models" / "gc-MTMR-12345.json"))
    assert all(out[f] == tool[f] for f in ("gc_dynamic_params_pos", "gc_dynamic_params_neg", "safe_upper_torque_limit"))
    for mode in ("eq20", "rest", "moving"):   # the console's terms on the session's test sweeps
        c = ex["console"][mode]["session-test"]
        assert {"exported_json", "dvrk_tool_json", "selected_model", "exported - tool", "clamped_fraction"} <= set(c)
        assert len(c["clamped_fraction"]["exported_json"]) == 6
    # a version-1 json at its beta amplitude is eq. 20 in the row's direction; limits +-1 N m clamp nothing here
    assert ex["console"]["moving"]["session-test"]["dvrk_tool_json"] == pytest.approx(
        ex["console"]["eq20"]["session-test"]["dvrk_tool_json"], abs=1e-9)
    assert ex["console"]["eq20"]["session-test"]["dvrk_tool_json"] == pytest.approx(
        ex["test_avg_rrmse"]["session-test"]["dvrk_tool_json"], abs=1e-3)
    rep = a["tool_reproduction"]          # the tool's fit replayed on the sweeps (not those the json came from)
    assert rep["layout"] == "matlab" and rep["n_params"] == 70 and set(rep["test"]) == {"session-test"}
    scramble_test_sweeps(session)
    b = real_arm.run_on(None, CFG, tmp_path / "out_b", session=session)   # the session in hand, no Config source
    assert a["selection"] == b["selection"]                                 # the choice never saw the test sweeps
    assert a["rrmse"]["session-test"]["PTM"] != b["rrmse"]["session-test"]["PTM"]   # the scramble reached them


def test_a_session_of_another_arm_is_refused(session, tmp_path):
    from synthetic_arm import write_arm  # a DFNN4GCC folder of a synthetic arm
    arm = write_arm(tmp_path / "data")
    with pytest.raises(ValueError, match="the session .* is of MTMR_12345, the arm folder of"):
        real_arm.run(CFG._replace(arm_dir=arm, dvrk_session=session), tmp_path / "out")
