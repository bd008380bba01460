"""The pose plan's pieces (pkd_jax.experiment.pose_planning), the planner's study
(pkd_jax.studies.plan_poses) and its script: limits from the collection config, the visiting
order is a short permutation, the approach path produces the chosen directions (and says which it cannot), the
script plans with the acquisition's next_rows from the model's members, its calibration report
is information only, the Config makes the command line's checks, and the outputs (CSV in
degrees, PNG, JSON) are written."""
from __future__ import annotations

import csv
import json

import jax.numpy as jnp
import numpy as np
import pytest

from conftest import cli_error
from pkd_jax.core.sampling import make_limits, within
from pkd_jax.core.types import DualNet, Stats
from pkd_jax.experiment import pose_planning as pp
from pkd_jax.experiment.results import predict_runs
from pkd_jax.teacher.mlse4pol import PTMParams

LOWER = [-9.0, -14.0, -34.0, -190.0, -85.0, -40.0]      # the MTML_34863 collection config (degrees)
UPPER = [18.0, 9.0, 34.0, 80.0, 175.0, 40.0]
CONFIG = {"joint_pos_upper_limit": UPPER, "joint_pos_lower_limit": LOWER, "coupling_index_list": [2, 3],
          "coupling_upper_limit": 9, "coupling_lower_limit": -11, "ARM_NAME": "MTML", "SN": "34863"}


@pytest.fixture(scope="module")
def limits(tmp_path_factory):
    p = tmp_path_factory.mktemp("cfg") / "dataCollection_config_customized.json"
    p.write_text(json.dumps(CONFIG))
    return pp.limits_from_config(p)


@pytest.fixture(scope="module")
def pool(limits):
    return pp.candidate_pool(limits, 3000, seed=1)


def test_limits_from_the_collection_config(limits, tmp_path):
    want = make_limits(LOWER, UPPER, (1, 2), -11, 9)
    np.testing.assert_allclose(limits.lower, np.radians(LOWER))
    np.testing.assert_allclose(limits.upper, np.radians(UPPER))
    assert limits.coupling == (1, 2) and limits.coupling_upper == pytest.approx(want.coupling_upper)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"joint_pos_upper_limit": UPPER}))
    with pytest.raises(ValueError, match=f"{bad}.*joint_pos_lower_limit"):
        pp.limits_from_config(bad)
    with pytest.raises(FileNotFoundError):
        pp.limits_from_config(tmp_path / "missing.json")


def test_the_visiting_order_is_a_short_permutation():
    # on a line, shuffled: from the origin the shortest open path visits them in sorted order
    x = np.array([5.0, 1.0, 4.0, 2.0, 3.0, 0.5])
    q = np.zeros((6, 2))
    q[:, 0] = x
    order = pp.visit_order(q, start=np.zeros(2))
    np.testing.assert_array_equal(order, np.argsort(x))
    assert pp.path_length(q, order, np.zeros(2)) == pytest.approx(5.0)
    # random poses: a permutation, never longer than the given order
    rng = np.random.default_rng(2)
    for _ in range(5):
        pts = rng.uniform(-1, 1, (25, 6))
        o = pp.visit_order(pts, start=np.zeros(6))
        assert sorted(o.tolist()) == list(range(25))
        assert pp.path_length(pts, o, np.zeros(6)) <= pp.path_length(pts, None, np.zeros(6)) + 1e-12


def _ensemble(m, hidden=(16, 16)):
    """m random dual-net members stacked on a leading axis (numpy weights: no op-by-op JAX)."""
    rng = np.random.default_rng(11)
    widths = (12, *hidden, 6)

    def net():
        return [(rng.normal(0, 1 / np.sqrt(a), (m, a, b)).astype(np.float32), rng.normal(0, 0.1, (m, b)).astype(np.float32))
                for a, b in zip(widths[:-1], widths[1:])]

    stats = Stats(rng.normal(0, 0.1, (m, 12)), rng.uniform(0.5, 1.5, (m, 12)),
                  rng.normal(0, 0.2, (m, 6)), rng.uniform(0.05, 0.15, (m, 6)))
    return DualNet(net(), net()), Stats(*(a.astype(np.float32) for a in stats))


def _theta():
    rng = np.random.default_rng(99)
    return PTMParams(*(jnp.asarray(a, jnp.float32) for a in (
        rng.normal(0, 0.05, 10), rng.normal(0, 0.02, (6, 5)), rng.normal(0, 0.02, (6, 5)))))


def test_the_approach_path_produces_the_chosen_directions(limits, pool):
    """Every pose is entered from a waypoint APPROACH back along its chosen directions, so the
    path produces them; where a waypoint would leave the coupling limit its coupled joints do not
    move in, and the directions reported are those the path gives; the extra travel is counted."""
    rng = np.random.default_rng(3)
    q = pool[:15]
    u = (rng.random(q.shape) < 0.5).astype(float)
    v = pp.approach_path(q, u, limits)
    np.testing.assert_array_equal(v.q, q[v.order])
    np.testing.assert_array_equal(pp.visit_order(q, v.start, limits), v.order)
    assert within(v.approach, limits).all()
    moved = np.abs(v.approach - v.q) > 1e-12
    np.testing.assert_array_equal(v.u[moved], u[v.order][moved])            # every joint that moves in: its u
    np.testing.assert_array_equal((v.q - v.approach > 0)[moved], u[v.order][moved] > 0.5)
    pts = np.vstack([v.start, np.stack([v.approach, v.q], 1).reshape(-1, 6)])
    assert v.path_length == pytest.approx(pp.path_length(pts))
    assert v.extra_travel == pytest.approx(v.path_length - pp.path_length(v.q, start=v.start)) and v.extra_travel > 0
    # a pose on the coupling's lower bound (q2 + q3 = -11 deg) entered from below on every joint:
    # the waypoint would leave the coupling limit, so q2 and q3 do not move in, and their
    # directions are those of the move from home to the waypoint
    low = np.radians([5.0, -5.0, -6.0, 10.0, 10.0, 10.0])
    w = pp.approach_path(low[None], np.ones((1, 6)), limits)
    np.testing.assert_array_equal(w.approach[0, 1:3], low[1:3])
    np.testing.assert_array_equal(w.u[0, [0, 3, 4, 5]], 1.0)
    np.testing.assert_array_equal(w.u[0, 1:3], 0.0)                          # home (0) -> -5, -6 deg: down
    # path_directions by hand: joint 0 goes up then down, joint 1 never moves (fallback kept)
    got = pp.path_directions(np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.0]]), [1, 2], np.array([[7.0, 7.0]] * 2))
    np.testing.assert_array_equal(got, [[1.0, 7.0], [0.0, 7.0]])


def test_write_pose_csv_and_plot_plan(limits, pool, tmp_path):
    q, u = pool[:5], (np.arange(30).reshape(5, 6) % 2).astype(float)
    path = pp.write_pose_csv(tmp_path / "plan.csv", q, u)
    rows = list(csv.reader(path.read_text().splitlines()))
    assert rows[0] == [f"q{j}_deg" for j in range(1, 7)] + [f"u{j}" for j in range(1, 7)]
    back = np.array([[float(x) for x in r[:6]] for r in rows[1:]])
    np.testing.assert_allclose(back, np.degrees(q), atol=5e-5)
    assert [r[6:] for r in rows[1:]] == [[str(int(x)) for x in ui] for ui in u]
    png = pp.plot_plan(tmp_path / "plan.png", pool[100:300], q, limits)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="directions 0"):
        pp.write_pose_csv(tmp_path / "x.csv", q, u + 0.5)


def test_the_script_writes_the_plan_and_reports_bad_input(tmp_path, capsys, sweep):
    from pkd_jax.experiment.cli import run_cli

    cfg = tmp_path / "dataCollection_config_customized.json"
    cfg.write_text(json.dumps(CONFIG))
    mod = sweep("plan_poses")
    res = mod.main(["--limits-json", str(cfg), "--k", "6", "--pool", "3000", "--out", str(tmp_path / "out")])
    assert res["criterion"] == "space filling" and len(res["q_deg"]) == 6 and res["cpu"]
    assert res["kind"] == ["fill"] * 6 and within(np.radians(res["q_deg"]), pp.limits_from_config(cfg)).all()
    for f in ("plan.csv", "plan.png", "plan.json"):
        assert (tmp_path / "out" / f).is_file()
    saved = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert saved["provenance"]["command"] and saved["planning_s"] >= 0
    assert "planned 6 poses" in capsys.readouterr().out
    assert run_cli(mod.main, ["--limits-json", str(tmp_path / "nope.json"), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error: limits config not found" in err[0]


def _arm_folder(root, sizes=(40, 20)):
    """A minimal DFNN4GCC arm folder: the collection config, a gc json, a 2-per-joint grid
    (both directions) as uniform/N4 and random splits of ``sizes`` (smooth made-up torques:
    the planner reads poses and limits, the calibration any torques)."""
    import itertools

    import scipy.io as sio

    arm = root / "MTML_12345"
    rng = np.random.default_rng(4)
    lo, hi = np.radians(LOWER), np.radians(UPPER)

    def save(rel, q, u):
        tau = np.sin(q) + 0.1 * u + 0.01 * rng.normal(size=q.shape)
        (arm / rel).parent.mkdir(parents=True, exist_ok=True)
        sio.savemat(str(arm / rel), {"input_mat": np.concatenate([np.sin(q), np.cos(q), u], 1), "output_mat": tau})

    ok = lambda q: q[(q[:, 1] + q[:, 2] >= np.radians(-11)) & (q[:, 1] + q[:, 2] <= np.radians(9))]
    grid = np.array(list(itertools.product(*[np.linspace(a + 0.1 * (b - a), b - 0.1 * (b - a), 2)
                                              for a, b in zip(lo, hi)])))
    grid[:, 2] = -grid[:, 1] + np.where(grid[:, 2] > 0, 1, -1) * np.radians(5.0)   # q2 + q3 = +-5 deg
    save("real/uniform/N4/D6_SinCosInput/dual/data/D6_SinCosInput.mat", np.concatenate([grid, grid]),
         np.concatenate([np.ones_like(grid), np.zeros_like(grid)]))
    for n in sizes:
        q = ok(lo + (hi - lo) * rng.random((20 * n, 6)))[:n]
        save(f"real/random/N{n}/D6_SinCosInput/data/D6_SinCosInput.mat", q, (rng.random((n, 6)) < 0.5).astype(float))
    (arm / "real" / "dataCollection_config_customized.json").write_text(json.dumps(CONFIG))
    th = _theta()
    g, pos, neg = (np.asarray(a, np.float64) for a in th)
    (arm / "real" / "gc-MTML-12345.json").write_text(json.dumps({"GC_controller": {
        "gc_dynamic_params_pos": [*g, *pos.ravel()], "gc_dynamic_params_neg": [*g, *neg.ravel()]}}))
    return arm, len(grid)


def test_the_script_plans_with_next_rows_and_the_calibration_is_information_only(tmp_path, sweep):
    from pkd_jax.deploy.export import export_ensemble
    from pkd_jax.deploy.settings import settings_from_dvrk
    from pkd_jax.experiment.acquisition import next_rows
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir
    from pkd_jax.recordings.splits import validation_roles

    arm_dir, n_grid = _arm_folder(tmp_path)
    arm = load_arm_dir(arm_dir)
    params, stats = _ensemble(10)
    settings, _ = settings_from_dvrk(arm.gc_controller)
    model = export_ensemble(tmp_path / "ens.npz", params, stats, (True,) * 6, arm.limits, settings, base=_theta())
    argv = ["--arm-dir", str(arm_dir), "--model", str(model), "--k", "5", "--pool", "600", "--out", str(tmp_path / "out")]
    res = sweep("plan_poses").main(argv)
    assert res["criterion"] == "integrated variance reduction" and res["recorded"] == 2 * n_grid
    assert res["model"]["members"] == 10 and res["model"]["gap_teacher"] == "the model's PTM base"
    assert res["kind"].count("fill") == 1 and res["recording_s"] == pytest.approx(5 * 0.96)
    cal = res["calibration"]
    assert cal["selection_split"] == "random/N20 (odd rows)" and cal["test_split"] == "random/N40"
    assert cal["selection"]["coverage_per_joint"] == [1.0] * 6   # 10 rows at 0.9: the 10th ratio covers all
    # the rows are next_rows' from the members plus their base, weighted by that base's torque,
    # the noise on the early-stopping rows of random/N20, the recorded grid kept away from
    members = type("Members", (), {"params": params, "stats": stats})

    def predict(q, u):
        return np.asarray(predict_runs(members, q, u, (True,) * 6), np.float64) + pp.teacher_predictions(_theta(), q, u)

    cand = pp.candidate_pool(arm.limits, 600, 0)
    train = arm.splits["uniform/N4"]
    want = next_rows(predict, cand, 5, arm.limits, teacher=_theta(), valid=validation_roles(arm.splits["random/N20"])[0],
                     recorded=np.asarray(train.q, np.float64), recorded_u=np.asarray(train.u, np.float64), seed=0)
    visit = pp.approach_path(cand[want.index], want.u, arm.limits)
    np.testing.assert_allclose(np.radians(res["q_deg"]), visit.q, atol=1e-6)
    assert res["u"] == visit.u.astype(int).tolist() and res["u_chosen"] == want.u[visit.order].astype(int).tolist()
    np.testing.assert_allclose(res["joint_weight"], want.weight, rtol=1e-6)
    rows = list(csv.reader((tmp_path / "out" / "plan.csv").read_text().splitlines()))
    assert rows[0][12:] == [f"a{j}_deg" for j in range(1, 7)] and len(rows) == 6
    # the calibration is information only: another level changes the report, never the plan
    res2 = sweep("plan_poses").main(argv[:-1] + [str(tmp_path / "out2"), "--level", "0.5"])
    assert res2["calibration"]["scale"] != cal["scale"] and res2["calibration"]["level"] == 0.5
    assert (res2["q_deg"], res2["u"], res2["joint_weight"]) == (res["q_deg"], res["u"], res["joint_weight"])


def test_the_plan_config_makes_the_command_lines_checks(tmp_path, capsys, sweep):
    """PlanConfig.validate raises each check of the command line from Python with its message;
    the script reports it as one line, exit 2, and writes nothing."""
    from pkd_jax.studies.plan_poses import PlanConfig

    cfg = tmp_path / "cfg.json"
    bad = {"one of the arguments --arm-dir --limits-json is required": dict(),
           "argument --limits-json: not allowed with argument --arm-dir": dict(arm_dir="a", limits_json="b"),
           "--k must be >= 1, got 0": dict(limits_json=cfg, k=0),
           "--k must be an integer, got 2.5": dict(limits_json=cfg, k=2.5),
           "--pool must be >= --k = 20, got 19": dict(limits_json=cfg, pool=19),
           "--k must be at most 128 with a --model (one trained ensemble plans one batch: record it, retrain, plan "
           "again), got 129": dict(limits_json=cfg, model="m.npz", k=129, pool=200),
           "--seconds-per-pose must be > 0, got 0.0": dict(limits_json=cfg, seconds_per_pose=0.0),
           "--gap-weight must be >= 0, got -1.0": dict(limits_json=cfg, gap_weight=-1.0),
           "--level must be in (0, 1), got 1.0": dict(limits_json=cfg, level=1.0)}
    for msg, kw in bad.items():
        with pytest.raises(ValueError) as e:
            PlanConfig(**kw).validate()
        assert str(e.value) == msg
    ok = PlanConfig(arm_dir=tmp_path, model=tmp_path / "m.npz").validate()
    assert (ok.arm_dir, ok.model, ok.limits_json) == (str(tmp_path), str(tmp_path / "m.npz"), None)
    assert ok.validate() == ok
    script = sweep("plan_poses")
    for args, msg in ((["--limits-json", str(cfg), "--k", "0"], "--k must be >= 1, got 0"),
                      (["--limits-json", str(cfg), "--k", "5", "--pool", "3"], "--pool must be >= --k = 5, got 3"),
                      (["--arm-dir", "a", "--limits-json", str(cfg)], "argument --limits-json: not allowed with "
                                                                        "argument --arm-dir"),
                      (["--level", "0.5"], "one of the arguments --arm-dir --limits-json is required")):
        line = cli_error(capsys, script.main, ["--out", str(tmp_path / "o"), *args])
        assert line.endswith(f"error: {msg}"), line
    assert not (tmp_path / "o").exists()


def test_the_command_line_builds_the_config_of_python(tmp_path, sweep, monkeypatch):
    """The script hands run() the Config a Python caller writes: the defaults, the quick preset with
    options over it, every option."""
    from pkd_jax.studies.plan_poses import PlanConfig

    script = sweep("plan_poses")
    seen = []
    monkeypatch.setattr(script, "run", lambda cfg, out, *, argv=None: seen.append((cfg, out, argv)))
    script.main(["--arm-dir", "ARM", "--out", "OUT"])
    assert seen[-1] == (PlanConfig(arm_dir="ARM").validate(), "OUT", ["--arm-dir", "ARM", "--out", "OUT"])
    assert (seen[-1][0].k, seen[-1][0].pool, seen[-1][0].level) == (20, pp.N_POOL, 0.9)
    script.main(["--quick", "--limits-json", "L.json", "--seed", "3", "--out", "OUT"])
    assert seen[-1][0] == PlanConfig.quick(limits_json="L.json", seed=3) == PlanConfig(limits_json="L.json", k=5,
                                                                                        pool=500, seed=3)
    full = ["--arm-dir", "ARM", "--k", "7", "--model", "M.npz", "--pool", "900", "--seed", "2", "--gap-weight", "0.5",
            "--level", "0.8", "--seconds-per-pose", "1.5", "--out", "OUT"]
    script.main(full)
    assert seen[-1][0] == PlanConfig(arm_dir="ARM", k=7, model="M.npz", pool=900, seed=2, gap_weight=0.5, level=0.8,
                                     seconds_per_pose=1.5)
