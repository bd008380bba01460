"""Tests of the twin MTM's calibration (pkd_jax.studies.twin.calibration, pkd_jax.studies.twin.replay,
pkd_jax.studies.twin.study, pkd_jax.arms.twin / registry, sweeps/twin.py and its old name
sweeps/calibrate_sim.py)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.io as sio

from conftest import REPO
from pkd_jax.arms import recorded_grid, twin
from pkd_jax.arms.mtm import ARMS, MTM_LIMITS
from pkd_jax.arms.registry import load_named
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.core.streams import stream_key
from pkd_jax.core.types import Samples
from pkd_jax.experiment.results import parse_arm_files
from pkd_jax.recordings.dfnn4gcc import ArmData, load_arm_dir
from pkd_jax.studies.twin import calibration as cal
from pkd_jax.studies.twin import replay as rpl
from pkd_jax.studies.twin.study import TwinConfig, check_arms
from pkd_jax.teacher.mlse4pol import identify, ptm_predict

SCRIPT = REPO / "sweeps" / "twin.py"


def _ones(n):
    return jnp.ones((n,), jnp.float32)


def test_paired_d_recovers_the_direction_part():
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (50, 6))
    u = rng.integers(0, 2, (50, 6)).astype(float)
    u2 = u.copy()
    u2[:, :3] = 1 - u2[:, :3]            # joints 1-3 flip between the visits, 4-6 do not
    d = 0.1 + 0.05 * q
    base = np.sin(q)
    tau = np.concatenate([base + (2 * u - 1) * d, base + (2 * u2 - 1) * d])
    qq = np.concatenate([q, q + 1e-4])
    got = cal.paired_d(qq, np.concatenate([u, u2]), tau)
    assert got.shape == (50, 6)
    np.testing.assert_allclose(np.sort(got[:, :3], 0), np.sort(d[:, :3], 0), atol=1e-12)
    assert np.all(np.isnan(got[:, 3:]))
    with pytest.raises(ValueError, match="visited twice"):
        cal.paired_d(q, u, tau[:50])


def test_pair_visits_finds_the_out_and_back_pairs():
    """Rows visited out and back (shuffled, 1e-3 rad apart, one pair exactly equal) pair up;
    a lone row and two rows further apart than PAIR_TOL_DEG do not."""
    rng = np.random.default_rng(4)
    base = rng.uniform(-1.5, 1.5, (30, 6))
    rows = np.concatenate([base, base + rng.normal(0, 1e-3, base.shape)])
    rows[30] = rows[0]                                   # an exact duplicate
    far = np.concatenate([base[:1] + 2.0, base[:1] + 2.0 + np.radians(cal.PAIR_TOL_DEG + 1)])
    rows = np.concatenate([rows, far, base[:1] - 2.0])   # rows 60, 61 too far apart; 62 alone
    perm = rng.permutation(len(rows))
    a, b = cal.pair_visits(rows[perm])
    got = sorted(tuple(sorted((perm[i], perm[j]))) for i, j in zip(a, b))
    assert got == [(k, k + 30) for k in range(30)]
    assert np.all(a < b)


def test_fast_least_squares_equals_identify():
    k = jax.random.PRNGKey(0)
    q = sample_q(k, 600, MTM_LIMITS)
    u = sample_u(jax.random.fold_in(k, 1), 600, 6)
    tau = jnp.sin(2 * q) + 0.1 * (2 * u - 1)
    tr, va = Samples(q[:400], u[:400], tau[:400], _ones(400)), Samples(q[400:], u[400:], tau[400:], _ones(200))
    x, info = cal.fit_on_valid(cal.lsq_ptm(tr, va), np.asarray(tr.tau), np.asarray(va.tau))
    ref = identify(tr.q, tr.u, tr.tau, degrees=[info["degree"]] * 6, ridge=info["ridge"])
    got = ptm_predict(cal.to_params(x, 6), va.q, va.u)
    np.testing.assert_allclose(np.asarray(got), np.asarray(ptm_predict(ref, va.q, va.u)), atol=2e-4)


def test_visit_std_is_the_part_beyond_a_quartic():
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, (4000, 6))
    d = 0.1 + 0.02 * q ** 2 + rng.normal(0, 0.01, q.shape) / np.sqrt(2)
    np.testing.assert_allclose(cal.visit_std(q, d), 0.01, rtol=0.05)


def _fake_arm(name, grid, u):
    s = Samples(jnp.asarray(grid, jnp.float32), jnp.asarray(u, jnp.float32), jnp.zeros(grid.shape), _ones(len(grid)))
    return ArmData(name, {"uniform/N4": s}, MTM_LIMITS, "test", None, None)


def test_grid_pattern_maps_rows_to_the_sim_grid():
    from pkd_jax.core.sampling import grid_configurations
    g = grid_configurations(MTM_LIMITS, 4)
    rng = np.random.default_rng(2)
    perm = rng.permutation(len(g))
    rows = np.concatenate([g[perm], g[perm][::-1]]) + rng.normal(0, 1e-3, (2 * len(g), 6))
    u = rng.integers(0, 2, rows.shape).astype(float)
    idx, u2 = recorded_grid.grid_pattern(_fake_arm("MTMR_1", rows, u))
    np.testing.assert_array_equal(idx[:len(g)], perm)
    np.testing.assert_array_equal(u2, u)
    idx_l, u_l = recorded_grid.grid_pattern(_fake_arm("MTML_1", rows * np.array([-1, 1, 1, -1, 1, -1]), u))
    np.testing.assert_array_equal(idx_l, idx)                       # mirrored back into the sim arm
    np.testing.assert_array_equal(u_l[:, 0], 1 - u[:, 0])
    with pytest.raises(ValueError, match="grid"):
        recorded_grid.grid_pattern(_fake_arm("MTMR_1", rng.uniform(-1, 1, (4 * len(g), 6)), np.ones((4 * len(g), 6))))


@pytest.mark.slow
def test_named_arms():
    assert ARMS == ("ideal", "twin")
    with pytest.raises(ValueError, match="unknown simulated arm 'nope'.*ideal"):
        load_named("nope")
    c = twin.constants()
    tw = load_named("twin")
    np.testing.assert_allclose(tw.arm.coupling.amp, c["coupling_amp"])
    q = sample_q(jax.random.PRNGKey(3), 5000, MTM_LIMITS)   # a bucket of 8192: where a batched term once went wrong
    from pkd_jax.arms import sim
    g_i, e_i, d_i = (np.asarray(x) for x in sim.static_terms(load_named("ideal").arm, q))
    g_t, e_t, d_t = (np.asarray(x) for x in sim.static_terms(tw.arm, q))
    np.testing.assert_allclose(g_i, g_t, rtol=1e-5, atol=1e-6)       # same kinematics and gravity (float32 rounding)
    extra = np.asarray(twin.coupled_torque(np.asarray(q, np.float64), twin.coupling(c), xp=np))
    np.testing.assert_allclose(e_t - e_i, extra, atol=1e-5)           # springs + cables + the coupled term
    bad = dict(c, visit_std=[-1.0] * 6)
    p = Path(pytest.importorskip("tempfile").mkdtemp()) / "t.json"
    p.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="visit_std"):
        twin.constants(p)


def test_basis_target_rules():
    """"best": per joint the lower validation RRMSE of the grid fit and the json PTM (an arm
    without a json keeps its grid fit); "grid": the grid fit; only arms with a large enough
    validation split set the target."""
    big = cal.VALID_MIN_ROWS
    real = {"A": {"beyond_basis_valid": [0.6, 0.2, 0.3], "json_ptm_valid": [0.7, 0.1, 0.2], "valid_rows": big},
            "B": {"beyond_basis_valid": [0.4, 0.4, 0.1], "json_ptm_valid": None, "valid_rows": big},
            "C": {"beyond_basis_valid": [0.0, 0.0, 0.0], "json_ptm_valid": [0.0] * 3, "valid_rows": big - 1}}
    for r in real.values():
        r.update(d_ratio=[0.1] * 3, visit_ratio=[0.05] * 3)
    assert cal.basis_target(real["A"]) == [0.6, 0.1, 0.2]
    assert cal.basis_target(real["A"], "grid") == [0.6, 0.2, 0.3]
    assert cal.basis_target(real["B"]) == [0.4, 0.4, 0.1]
    tg = cal.targets(real)
    np.testing.assert_allclose(tg["beyond_basis_valid"], [0.5, 0.25, 0.15])
    assert tg["beyond_basis_arms"] == ["A", "B"] and tg["beyond_basis_rule"] == "best"
    np.testing.assert_allclose(cal.targets(real, "grid")["beyond_basis_valid"], [0.5, 0.3, 0.2])
    with pytest.raises(ValueError, match="unknown outside-the-basis rule 'json'"):
        cal.targets(real, "json")


@pytest.mark.slow
def test_packaged_twin_measures_as_its_derivation_expects(data_dir):
    """The packaged twin, simulated by MJX (pkd_jax.arms.registry -> sim) and measured like a real
    arm, has the rms_d / rms_tau that its twin.json's derivation computed in numpy from the ideal
    arm's terms (expected_d_ratio), within 3 % per joint, and the real arms' per-visit std /
    rms_tau (the target) within 15 %: this fails if the simulator and the derivation disagree on
    the friction scale, the coupled term or the per-visit noise. The ideal arm, measured the same
    way, is off the d ratio by > 1.5x on J1-J3."""
    c = twin.constants()
    idx, u = recorded_grid.grid_pattern(load_arm_dir(data_dir / c["pattern_arm"]))
    got = {}
    for name in ("twin", "ideal"):
        named = load_named(name)
        got[name] = cal.measure_sim(recorded_grid.sim_sets(named.arm, named.noise,
                                                               stream_key(0, recorded_grid.GRID_STREAM), idx, u))
    d_twin = np.asarray(got["twin"]["d_ratio"]) / np.asarray(c["expected_d_ratio"])
    np.testing.assert_allclose(d_twin, 1.0, atol=0.03)
    np.testing.assert_allclose(np.asarray(got["twin"]["visit_ratio"]) / np.asarray(c["targets"]["visit_ratio"]), 1.0,
                               atol=0.15)
    d_ideal = np.asarray(got["ideal"]["d_ratio"]) / np.asarray(c["targets"]["d_ratio"])
    assert np.all(np.abs(np.log(d_ideal[:3])) > np.log(1.5)), d_ideal


def _scrambled(arm: ArmData, names, seed: int = 0) -> ArmData:
    """The arm with the torques of the splits ``names`` replaced by noise of the same scale."""
    rng = np.random.default_rng(seed)
    splits = dict(arm.splits)
    for k in names:
        s = splits[k]
        tau = np.asarray(s.tau)
        splits[k] = s._replace(tau=jnp.asarray(rng.permutation(tau) * rng.normal(1.0, 0.5, tau.shape), jnp.float32))
    return arm._replace(splits=splits)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:MTMR_28002. no dataCollection")
def test_derivation_never_reads_a_test_split(data_dir):
    """Every test-split torque of every real arm scrambled: the measurement's test-split numbers
    change, the derived twin (twin.json's dict) stays identical. The validation split scrambled
    instead: the twin's targets change (the derivation does read it). --quick sizes."""
    quick = TwinConfig.quick()
    arms = [load_arm_dir(p) for p in cal.real_arm_dirs(data_dir)]
    idx, u = recorded_grid.grid_pattern(arms[0])
    ideal = load_named("ideal").arm

    def derive(arm_list):
        real = {a.name: cal.measure_real(a) for a in arm_list}
        tw = cal.derive_twin(ideal, real, idx, u, jax.random.PRNGKey(0), quick.derive_valid, quick.derive_points)
        return real, tw

    real0, tw0 = derive(arms)
    tests = {a.name: real0[a.name]["test_splits"] for a in arms}
    real1, tw1 = derive([_scrambled(a, tests[a.name]) for a in arms])
    for a in arms:
        for k in tests[a.name]:
            assert real1[a.name]["beyond_basis"][k] != real0[a.name]["beyond_basis"][k]
            if real0[a.name]["json_ptm"] is not None:
                assert real1[a.name]["json_ptm"][k] != real0[a.name]["json_ptm"][k]
    assert json.dumps(tw1) == json.dumps(tw0)
    valid = {a.name: cal.measure_real(_scrambled(a, [real0[a.name]["valid_split"]])) for a in arms[:1]}
    mixed = {**{k: v for k, v in real0.items()}, **valid}
    assert cal.targets(mixed)["beyond_basis_valid"] != tw0["targets"]["beyond_basis_valid"]


def test_comparison_with_a_real_study():
    """The real arm's LfS / PKD come from a real-arm results.json (rrmse[split][method]); the
    ratio is replay / real, within +-25 % or not, PKD < LfS on each side; a results.json of
    another arm or without the split is refused."""
    res = {"arm": "MTML_1", "config": {"seeds": 10},
           "rrmse": {"N400": {m: {"avg_mean": v, "avg_std": 1.0, "per_joint_mean": [v] * 6}
                              for m, v in (("PTM", 30.0), ("LfS", 40.0), ("PKD", 20.0))}}}
    study = rpl.study_rows(res, "MTML_1", "random/N400")
    assert study["LfS"] == {"mean": 40.0, "std": 1.0, "per_joint": [40.0] * 6, "seeds": 10}
    meas = {"beyond_basis": {"random/N400": [0.5] * 6}, "json_ptm": {"random/N400": [0.3] * 6}}
    fig = rpl.real_figures(meas, "random/N400", study, {"file": "r.json"})
    rp = {"PTM": {"avg": 36.0, "per_joint": [36.0] * 6},
          "LfS": {"avg_mean": 31.0, "avg_std": 2.0, "per_joint_mean": [31.0] * 6},
          "PKD": {"avg_mean": 26.0, "avg_std": 0.5, "per_joint_mean": [26.0] * 6}}
    c = rpl.compare(rp, fig)
    assert c["PTM"]["ratio"] == pytest.approx(1.2) and c["PTM"]["within"]
    assert c["PTM_lsq"]["ratio"] == pytest.approx(0.72) and not c["PTM_lsq"]["within"]
    assert c["LfS"]["ratio"] == pytest.approx(0.775) and c["LfS"]["within"]
    assert c["PKD"]["ratio"] == pytest.approx(1.3) and not c["PKD"]["within"]
    assert c["PKD_below_LfS"] == {"replay": True, "real": True}
    absent = rpl.compare(rp, rpl.real_figures(meas, "random/N400"))
    assert absent["LfS"]["real"] is None and absent["LfS"]["within"] is None and absent["PKD_below_LfS"]["real"] is None
    with pytest.raises(ValueError, match="arm 'MTML_1', not 'MTML_2'"):
        rpl.study_rows(res, "MTML_2", "random/N400")
    with pytest.raises(ValueError, match="no test split 'N40'"):
        rpl.study_rows(res, "MTML_1", "random/N40")


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)


def test_config_rejects_impossible_settings(capsys, sweep):
    """TwinConfig.validate makes every check of the command line (a Python caller gets them too,
    those against the arms named by ``arm`` included); both scripts report the same message as
    one line, exit 2."""
    d = dict(data="D")
    bad = {"--data is required": dict(),
           "--seeds must be >= 1, got 0": dict(d, seeds=0),
           "--max-epochs must be >= 1, got 0": dict(d, max_epochs=0),
           "--teacher-samples must be >= 1, got -1": dict(d, T_p=-1),
           "TwinConfig.derive_valid must be >= 1, got 0": dict(d, derive_valid=0),
           "TwinConfig.derive_points must be >= 1, got 0": dict(d, derive_points=0),
           "--sim 'robot' is not a simulated arm (known: ['ideal', 'twin'])": dict(d, sim=("twin", "robot")),
           "--basis-target must be one of ['best', 'grid'], got 'json'": dict(d, basis_target="json"),
           "--real-results 'MTML_1': expected ARM=FILE": dict(d, real_results=("MTML_1",)),
           "--real-results names 'A' twice": dict(d, real_results=("A=x.json", "A=y.json")),
           "--pattern-arm 'A' is the left-out arm": dict(d, leave_out="A", pattern_arm="A"),
           "--leave-out 'C' is not among the measured arms ['A', 'B']": dict(d, arm=("A", "B"), leave_out="C"),
           "--leave-out 'A' leaves no real arm": dict(d, arm=("A",), leave_out="A"),
           "--pattern-arm 'C' is not among the measured arms ['A', 'B']": dict(d, arm=("A", "B"), pattern_arm="C"),
           "--real-results 'B' is not among the measured arms ['A']": dict(d, arm=("A",), real_results=("B=r.json",))}
    for msg, kw in bad.items():
        with pytest.raises(ValueError) as e:
            TwinConfig(**kw).validate()
        assert msg in str(e.value), (msg, str(e.value))
    from pkd_jax.experiment.cli import run_cli
    for script in ("twin", "calibrate_sim"):
        assert run_cli(sweep(script).main, ["--out", "x", "--data", "D", "--seeds", "0"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].endswith("error: --seeds must be >= 1, got 0"), err
    # the checked config: names as tuples, the simulated arms resolved, {ARM: FILE} as its items
    c = TwinConfig(data="D", arm="MTML_1", real_results={"MTML_1": "r.json"}).validate()
    assert (c.data, c.arm, c.sim, c.real_results) == (Path("D"), ("MTML_1",), ARMS, ("MTML_1=r.json",))
    assert TwinConfig(data="D", leave_out="A").validate().sim == ("twin",)
    assert parse_arm_files(c.real_results) == {"MTML_1": Path("r.json")}
    assert check_arms(TwinConfig(data="D", leave_out="MTML_2").validate(), ["MTMR_3", "MTML_2", "MTML_4"]) == (
        ["MTMR_3", "MTML_4"], "MTML_4")                       # the pattern arm: the first MTML the derivation uses


def test_cli_builds_the_config(sweep, monkeypatch):
    """The command line (sweeps/twin.py and its old name sweeps/calibrate_sim.py) builds the
    Config that TwinConfig.quick(...) / TwinConfig(...) give from Python; the presets are the old
    script's QUICK / FULL values."""
    q, f = TwinConfig.quick(), TwinConfig()
    assert (q.seeds, q.max_epochs, q.T_p, q.derive_valid, q.derive_points, q.preset) == (2, 15, 2000, 500, 9, "quick")
    assert (f.seeds, f.max_epochs, f.T_p, f.derive_valid, f.derive_points, f.preset) == (10, 2000, 30000, 2000, 17,
                                                                                         "default")
    args = ["--out", "o", "--data", "D", "--quick", "--seeds", "3", "--teacher-samples", "500", "--arm", "MTML_1",
            "MTML_2", "--leave-out", "MTML_1", "--real-results", "MTML_1=r.json", "--no-replay", "--basis-target",
            "grid", "--seed", "4"]
    want = TwinConfig.quick(data=Path("D"), seeds=3, T_p=500, arm=("MTML_1", "MTML_2"), leave_out="MTML_1",
                            real_results=("MTML_1=r.json",), replay=False, basis_target="grid", seed=4).validate()
    full = ["--out", "o", "--data", "D", "--sim", "ideal", "--pattern-arm", "MTMR_2", "--max-epochs", "7"]
    for script in ("twin", "calibrate_sim"):
        mod = sweep(script)
        monkeypatch.setattr(mod, "run", lambda cfg, out, **kw: (cfg, out, kw))
        cfg, out, kw = mod.main(args)
        assert cfg == want and out == "o" and kw == {"argv": args}   # no cells: no recompute
        with pytest.raises(SystemExit):                                # ... and no --recompute
            mod.main(args + ["--recompute"])
        assert cfg.sim == ("twin",) and cfg.derive_points == 9 and cfg.max_epochs == 15
        cfg = mod.main(full)[0]
        assert cfg == TwinConfig(data=Path("D"), sim=("ideal",), pattern_arm="MTMR_2", max_epochs=7).validate()
        assert (cfg.seeds, cfg.T_p, cfg.derive_valid, cfg.replay, cfg.preset) == (10, 30000, 2000, True, "default")


def test_run_checks_the_arm_folders(tmp_path):
    """run() from Python makes the checks that need DATA's arm folders (before any measurement):
    the arm folder's layout, --leave-out / --real-results arms not among them, a missing
    results.json."""
    from pkd_jax.studies.twin.study import run
    with pytest.raises(FileNotFoundError, match="no arm folder"):
        run(TwinConfig(data=tmp_path), tmp_path / "o")
    with pytest.raises(FileNotFoundError, match="not a folder"):
        run(TwinConfig(data=tmp_path / "none"), tmp_path / "o")
    arm = tmp_path / "MTML_1" / "real" / "random" / "N40" / "D6_SinCosInput" / "data"
    arm.mkdir(parents=True)
    sio.savemat(arm / "x.mat", {"input_mat": np.zeros((3, 18)), "output_mat": np.zeros((3, 6))})
    for kw, msg in ((dict(leave_out="MTMX_9"), "--leave-out 'MTMX_9' is not among the measured arms ['MTML_1']"),
                    (dict(leave_out="MTML_1"), "leaves no real arm"),
                    (dict(real_results=("MTMX_9=r.json",)), "--real-results 'MTMX_9' is not among"),
                    (dict(real_results=(f"MTML_1={tmp_path / 'none.json'}",)), "no such file"),
                    (dict(arm=("MTMX_9",)), "--arm 'MTMX_9' is not an arm of"),
                    (dict(), "uniform/N4")):
        with pytest.raises((ValueError, FileNotFoundError), match=re.escape(msg)):
            run(TwinConfig(data=tmp_path, **kw), tmp_path / "o")
    assert not (tmp_path / "o" / "twin.json").exists()


@pytest.mark.slow
def test_cli_bad_input(tmp_path):
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "no arm folder" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    arm = tmp_path / "MTML_1" / "real" / "random" / "N40" / "D6_SinCosInput" / "data"
    arm.mkdir(parents=True)
    sio.savemat(arm / "x.mat", {"input_mat": np.zeros((3, 18)), "output_mat": np.zeros((3, 6))})
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "MTML_1" in r.stderr and "uniform/N4" in r.stderr
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"), "--arm", "MTMX_9")
    assert r.returncode == 2 and "'MTMX_9'" in r.stderr and "MTML_1" in r.stderr
    r = _cli("--data", str(tmp_path), "--out", str(tmp_path / "o"), "--sim", "robot")
    assert r.returncode == 2 and "'robot'" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_quick_leave_out_run(tmp_path, data_dir):
    """--quick --leave-out MTML_34863 on the two MTMLs: the twin is derived from MTML_41878 alone
    (its grid pattern too), the replay is compared with MTML_34863's own test splits: its json
    PTM measured from its recordings (README: 30.2 % on N400, 30.9 % on N40), LfS / PKD from the
    given results.json, marked as predicted."""
    fake = {"arm": "MTML_34863", "config": {"seeds": 3}, "provenance": {"command": "real_mtm.py", "commit": "abc"},
            "rrmse": {k: {m: {"avg_mean": v, "avg_std": 0.5, "per_joint_mean": [v] * 6}
                          for m, v in (("PTM", 30.0), ("LfS", 40.0), ("PKD", 20.0))} for k in ("N40", "N400")}}
    ref = tmp_path / "results.json"
    ref.write_text(json.dumps(fake))
    out = tmp_path / "o"
    r = _cli("--data", str(data_dir), "--out", str(out), "--quick", "--arm", "MTML_34863", "MTML_41878",
             "--leave-out", "MTML_34863", "--real-results", f"MTML_34863={ref}")
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((out / "calibration.json").read_text())
    tw = json.loads((out / "twin.json").read_text())
    assert tw["left_out"] == "MTML_34863" and tw["pattern_arm"] == "MTML_41878"
    assert tw["targets"]["arms"] == ["MTML_41878"] and tw["targets"]["beyond_basis_arms"] == ["MTML_41878"]
    assert list(res["real"]) == ["MTML_41878"] and res["left_out"]["arm"] == "MTML_34863"
    assert 0.05 < res["real"]["MTML_41878"]["d_ratio"][1] < 0.15
    assert set(res["sim"]) == {"twin"} and set(res["sim"]["twin"]["replay"]) == {"PTM", "LfS", "PKD"}
    rest = res["sim"]["twin"]["replay"]["PKD"]["at_rest"]       # tau_c at rest, the floor beside
    assert set(rest) == {"rest", "tau_c", "gravity"} and 0 < res["sim"]["twin"]["rest_floor"]["avg_mean"] < 100
    c = res["comparison"]["MTML_34863"]
    assert c["role"] == "predicted" and "MTML_34863" in res["roles"]["predicted"]
    n400, n40 = c["splits"]["random/N400"], c["splits"]["random/N40"]
    assert n400["rows"] == 400 and n400["PTM"]["real"]["mean"] == pytest.approx(30.2, abs=0.05)
    assert n40["PTM"]["real"]["mean"] == pytest.approx(30.9, abs=0.05)
    lfs = res["sim"]["twin"]["replay"]["LfS"]["avg_mean"]
    assert n400["LfS"]["real"]["mean"] == 40.0 and n400["LfS"]["ratio"] == pytest.approx(lfs / 40.0)
    assert (out / "calibration.csv").read_text().startswith("#")
    assert (out / "calibration_d_ratio.png").stat().st_size > 1000
    assert "predicted" in (out / "table.txt").read_text()
