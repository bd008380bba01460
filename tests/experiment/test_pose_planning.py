"""The pose planner (pkd_jax.experiment.pose_planning), its study (pkd_jax.studies.plan_poses)
and script: planned poses respect the box and the coupling limit, a batch spreads out instead
of piling onto one peak, rows of fixed direction are scored at their own direction, the
D-optimal start raises log det at every pick and beats random designs, the visiting order is
a short permutation, the spread is weighted by 1 / RMS teacher torque whatever the calibration,
the Config makes the command line's checks, and the outputs (CSV in degrees, PNG, JSON) are
written."""
from __future__ import annotations

import csv
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import cli_error
from pkd_jax.core.sampling import make_limits, within
from pkd_jax.core.types import DualNet, Stats
from pkd_jax.experiment import pose_planning as pp
from pkd_jax.experiment.results import predict_runs
from pkd_jax.experiment.uncertainty import ensemble_spread
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_both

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


def _peak_spread(limits, centre, width=0.05):
    """spread_fn with one narrow peak at ``centre`` (range-normalised), positive direction larger
    on the even joints."""
    z0 = pp.normalise(centre, limits)

    def fn(q):
        z = pp.normalise(q, limits)
        s = 0.1 + np.exp(-((z - z0) ** 2).sum(-1) / (2 * width ** 2))
        out = np.repeat(s[:, None, None], 2, axis=-1).repeat(limits.lower.size, axis=1)
        out[:, ::2, 1] *= 1.5
        return out

    return fn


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


@pytest.mark.parametrize("criterion", ["ensemble-spread", "d-optimal"])
def test_every_planned_pose_is_inside_the_limits_and_distinct(limits, criterion):
    # the coupling binds: most poses of the joint box violate q2 + q3 in [-11, 9] deg
    box = np.random.default_rng(0).uniform(limits.lower, limits.upper, (20000, 6))
    assert within(box, limits).mean() < 0.5
    fn = _peak_spread(limits, np.zeros(6)) if criterion == "ensemble-spread" else None
    plan = pp.plan_poses(limits, 15, fn, n_pool=3000, seed=3)     # the pool fixture's size: one compile
    assert plan.criterion == criterion
    assert plan.q.shape == (15, 6) and plan.u.shape == (15, 6)
    assert within(plan.q, limits).all()
    assert len(np.unique(plan.q, axis=0)) == 15
    assert set(np.unique(plan.u)) <= {0.0, 1.0}
    # a given pool: outside rows are refused, duplicates collapse
    with pytest.raises(ValueError, match="outside the joint limits"):
        pp.plan_poses(limits, 2, fn, pool=np.full((3, 6), 3.0))
    dup = np.repeat(plan.q[:4], 3, axis=0)
    with pytest.raises(ValueError, match="4 distinct poses, fewer than k = 5"):
        pp.plan_poses(limits, 5, fn, pool=dup)


def test_a_batch_spreads_out_around_a_narrow_peak(limits, pool):
    fn = _peak_spread(limits, pool[17])
    score, u = pp.pose_scores(fn(pool))
    k = 10
    idx, got = pp.greedy_batch(pool, score, k, limits)
    assert idx[0] == np.argmax(score) and got[0] == score.max()
    z = pp.normalise(pool, limits)

    def min_pair(ix):
        d = np.linalg.norm(z[ix][:, None] - z[ix][None], axis=-1)
        return d[np.triu_indices(len(ix), 1)].min()

    top = np.argsort(-score)[:k]
    assert min_pair(idx) > 3 * min_pair(top)
    assert min_pair(idx) > pp.LENGTH_SCALE
    # recorded poses repel too: with the peak recorded, the first pick leaves its neighbourhood
    idx_r, _ = pp.greedy_batch(pool, score, 1, limits, recorded=pool[17:18])
    assert np.linalg.norm(z[idx_r[0]] - z[17]) > 0.1
    # per joint the direction of the larger spread: positive on even joints, ties -> positive
    np.testing.assert_array_equal(u[0], np.ones(6))
    s = np.array([[[1.0, 2.0], [3.0, 1.0]]])                # joint 1: pos larger, joint 2: neg larger
    sc, uu = pp.pose_scores(s)
    np.testing.assert_array_equal(uu, [[1.0, 0.0]])
    assert sc[0] == 3.0 and pp.pose_scores(s, "mean", weight=[1.0, 0.5])[0][0] == pytest.approx(1.75)


def test_d_optimal_raises_log_det_at_every_pick_and_beats_random_poses(limits, pool):
    cand = pool[:800]
    k = 12
    des = pp.d_optimal(cand, k)
    assert len(set(des.index.tolist())) == k
    assert np.all(np.diff(des.log_det) > 0)
    # the incremental (Woodbury) bookkeeping equals the direct log det of the chosen rows
    direct = pp.information_log_det(cand[des.index], des.u, des.scale)
    assert des.log_det[-1] == pytest.approx(direct, rel=1e-8, abs=1e-6)
    rng = np.random.default_rng(5)
    for _ in range(20):
        ix = rng.choice(len(cand), k, replace=False)
        u = (rng.random((k, 6)) < 0.5).astype(float)
        assert pp.information_log_det(cand[ix], u, des.scale) < des.log_det[-1]
    # recorded poses enter the start: a grid already measured raises log det before any pick
    rec = pool[2000:2100]
    des_r = pp.d_optimal(cand, 3, recorded=rec)
    assert des_r.log_det[0] > des.log_det[0] + 100
    assert des_r.log_det[-1] == pytest.approx(
        pp.information_log_det(cand[des_r.index], des_r.u, des_r.scale, recorded=rec), rel=1e-8)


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


def test_planning_from_a_ten_member_ensemble(limits, pool):
    params, stats = _ensemble(10)
    theta = _theta()
    fn = pp.ensemble_spread_fn(params, stats, (True,) * 6, teacher=theta)
    cand, recorded = pool, pool[2000:2500]        # recorded poses in the pool score 0 there
    t0 = time.perf_counter()
    plan = pp.plan_poses(limits, 20, fn, recorded=recorded, pool=cand)
    print(f"K=20 from 10 members over {len(cand)} candidates (incl. compile): {time.perf_counter() - t0:.2f} s")
    assert within(plan.q, limits).all() and len(np.unique(plan.q, axis=0)) == 20
    # the spread is the members' disagreement plus the teacher gap, per direction
    sp = fn(cand)
    res = type("Members", (), {"params": params, "stats": stats})
    pos = np.asarray(predict_runs(res, cand, np.ones_like(cand), (True,) * 6))
    tp, _ = jax.jit(ptm_both)(theta, jnp.asarray(cand, jnp.float32))
    np.testing.assert_allclose(sp[..., 1], ensemble_spread(pos, np.asarray(tp))[1], rtol=1e-5, atol=1e-7)
    # each pose is approached per joint from the direction of the larger spread, scored by it
    at = np.array([np.flatnonzero((cand == qi).all(1))[0] for qi in plan.q])
    np.testing.assert_array_equal(plan.u, (sp[at, :, 1] >= sp[at, :, 0]).astype(float))
    np.testing.assert_allclose(plan.score, sp[at].max(-1).max(-1))
    # no pose of the batch sits on a recorded one; the path begins at the MTM's home (zero)
    z, zr = pp.normalise(plan.q, limits), pp.normalise(recorded, limits)
    assert np.linalg.norm(z[:, None] - zr[None], axis=-1).min() > 0.02
    assert np.allclose(plan.start, 0.0)
    assert plan.path_length == pytest.approx(pp.path_length(plan.q, None, plan.start))


def test_write_plan_and_plot_plan(limits, pool, tmp_path):
    q, u = pool[:5], (np.arange(30).reshape(5, 6) % 2).astype(float)
    path = pp.write_plan(tmp_path / "plan.csv", q, u)
    rows = list(csv.reader(path.read_text().splitlines()))
    assert rows[0] == [f"q{j}_deg" for j in range(1, 7)] + [f"u{j}" for j in range(1, 7)]
    back = np.array([[float(x) for x in r[:6]] for r in rows[1:]])
    np.testing.assert_allclose(back, np.degrees(q), atol=5e-5)
    assert [r[6:] for r in rows[1:]] == [[str(int(x)) for x in ui] for ui in u]
    png = pp.plot_plan(tmp_path / "plan.png", pool[100:300], q, limits)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="directions 0"):
        pp.write_plan(tmp_path / "x.csv", q, u + 0.5)


def test_the_script_writes_the_plan_and_reports_bad_input(tmp_path, capsys, sweep):
    from pkd_jax.experiment.cli import run_cli

    cfg = tmp_path / "dataCollection_config_customized.json"
    cfg.write_text(json.dumps(CONFIG))
    mod = sweep("plan_poses")
    res = mod.main(["--limits-json", str(cfg), "--k", "6", "--pool", "3000", "--out", str(tmp_path / "out")])
    assert res["criterion"] == "d-optimal" and len(res["q_deg"]) == 6 and res["cpu"]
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


def test_the_script_weights_the_spread_by_the_teachers_rms_torque_not_by_the_calibration(tmp_path, sweep):
    from pkd_jax.deploy.export import export_ensemble
    from pkd_jax.deploy.settings import settings_from_dvrk
    from pkd_jax.recordings.dfnn4gcc import load_arm_dir

    arm_dir, n_grid = _arm_folder(tmp_path)
    arm = load_arm_dir(arm_dir)
    params, stats = _ensemble(10)     # the shapes (and pool) of the tests above: their compiled programs
    settings, _ = settings_from_dvrk(arm.gc_controller)
    model = export_ensemble(tmp_path / "ens.npz", params, stats, (True,) * 6, arm.limits, settings, base=_theta())
    argv = ["--arm-dir", str(arm_dir), "--model", str(model), "--k", "5", "--pool", "3000", "--out", str(tmp_path / "out")]
    res = sweep("plan_poses").main(argv)
    assert res["criterion"] == "ensemble-spread" and res["recorded"] == 2 * n_grid
    assert res["model"]["members"] == 10 and res["model"]["gap_teacher"] == "the model's PTM base"
    cal = res["calibration"]
    assert cal["selection_split"] == "random/N20 (odd rows)" and cal["test_split"] == "random/N40"
    # 10 selection rows at level 0.9: the 10th smallest ratio, so every selection row is covered
    assert cal["selection"]["coverage_per_joint"] == [1.0] * 6
    # the joint weight is the pose-efficiency study's rule: 1 / RMS of the gap teacher's torque (here
    # the model's PTM base) over the candidates approached with u = 1
    cand = pp.candidate_pool(arm.limits, 3000, 0)
    tau = np.asarray(jax.jit(ptm_both)(_theta(), jnp.asarray(cand, jnp.float32))[0], np.float64)
    np.testing.assert_allclose(res["joint_weight"], 1 / np.sqrt((tau ** 2).mean(0)), rtol=1e-5)
    # the rows are plan_next's with that rule, the members plus their base, the recorded grid
    fn = pp.ensemble_spread_fn(params, stats, (True,) * 6, teacher=_theta(), base=_theta())
    plan = pp.plan_next(cand, 5, arm.limits, fn, np.asarray(arm.splits["uniform/N4"].q, np.float64),
                        weight=lambda q, u: pp.torque_weight(_theta(), q, u))
    np.testing.assert_allclose(np.radians(res["q_deg"]), plan.q, atol=1e-6)
    assert res["u"] == plan.u.astype(int).tolist() and within(plan.q, arm.limits).all()
    # the calibration is information only: another level changes the report, never the plan
    res2 = sweep("plan_poses").main(argv[:-1] + [str(tmp_path / "out2"), "--level", "0.5"])
    assert res2["calibration"]["scale"] != cal["scale"] and res2["calibration"]["level"] == 0.5
    assert (res2["q_deg"], res2["u"], res2["joint_weight"]) == (res["q_deg"], res["u"], res["joint_weight"])


def test_rows_of_fixed_direction_are_scored_at_their_own_direction(limits, pool):
    """plan_next on a recording's rows (directions given): each row's spread at its own direction
    times the weight, the worst joint, then the greedy batch; pick order without a path."""
    params, stats = _ensemble(10)
    theta = _theta()
    fn = pp.ensemble_spread_fn(params, stats, (True,) * 6, teacher=theta)
    cand, recorded = pool[:1200], pool[2000:2300]
    u = (np.random.default_rng(8).random(cand.shape) < 0.5).astype(float)
    weight = lambda q, uu: pp.torque_weight(theta, q, uu)
    plan = pp.plan_next(cand, 12, limits, fn, recorded, cand_u=u, weight=weight, visit=False)
    res = type("Members", (), {"params": params, "stats": stats})
    preds = np.asarray(predict_runs(res, cand, u, (True,) * 6), np.float64)
    t = pp.teacher_predictions(theta, cand, u)          # the teacher at each row's own direction
    both = jax.jit(ptm_both)(theta, jnp.asarray(cand, jnp.float32))
    np.testing.assert_allclose(t, np.where(u > 0.5, *(np.asarray(b, np.float64) for b in both)), rtol=1e-6, atol=1e-7)
    w = 1 / np.sqrt((t ** 2).mean(0))
    score = (ensemble_spread(preds, t)[1] * w).max(-1)
    np.testing.assert_allclose(pp.torque_weight(theta, cand, u), w, rtol=1e-12)
    assert plan.score_max == pytest.approx(score.max(), rel=1e-5)
    want, _ = pp.greedy_batch(cand, score, 12, limits, recorded)
    np.testing.assert_array_equal(plan.index, want)
    np.testing.assert_array_equal(plan.q, cand[want])
    np.testing.assert_array_equal(plan.u, u[want])        # the rows' own directions, never re-chosen
    np.testing.assert_allclose(plan.score, score[want], rtol=1e-5)
    # with the path: the same rows in visit_order from the start pose
    walk = pp.plan_next(cand, 12, limits, fn, recorded, cand_u=u, weight=weight)
    order = pp.visit_order(plan.q, walk.start)
    np.testing.assert_array_equal(walk.index, want[order])
    assert walk.path_length == pytest.approx(pp.path_length(plan.q, order, walk.start))
    with pytest.raises(ValueError, match=r"joint weight must be \(6,\)"):
        pp.plan_next(cand, 2, limits, fn, cand_u=u, weight=lambda q, uu: np.ones(5))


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
           "--length-scale must be > 0, got 0.0": dict(limits_json=cfg, length_scale=0.0),
           "--gap-weight must be >= 0, got -1.0": dict(limits_json=cfg, gap_weight=-1.0),
           "--level must be in (0, 1), got 1.0": dict(limits_json=cfg, level=1.0),
           "--reduce must be 'max' or 'mean', got 'sum'": dict(limits_json=cfg, reduce="sum")}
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
    monkeypatch.setattr(script, "run", lambda cfg, out, *, recompute=False, argv=None: seen.append((cfg, out, argv)))
    script.main(["--arm-dir", "ARM", "--out", "OUT"])
    assert seen[-1] == (PlanConfig(arm_dir="ARM").validate(), "OUT", ["--arm-dir", "ARM", "--out", "OUT"])
    assert (seen[-1][0].k, seen[-1][0].pool, seen[-1][0].level) == (20, pp.N_POOL, 0.9)
    script.main(["--quick", "--limits-json", "L.json", "--seed", "3", "--out", "OUT"])
    assert seen[-1][0] == PlanConfig.quick(limits_json="L.json", seed=3) == PlanConfig(limits_json="L.json", k=5,
                                                                                        pool=500, seed=3)
    full = ["--arm-dir", "ARM", "--k", "7", "--model", "M.npz", "--pool", "900", "--seed", "2", "--length-scale", "0.3",
            "--reduce", "mean", "--gap-weight", "0.5", "--level", "0.8", "--out", "OUT"]
    script.main(full)
    assert seen[-1][0] == PlanConfig(arm_dir="ARM", k=7, model="M.npz", pool=900, seed=2, length_scale=0.3,
                                     reduce="mean", gap_weight=0.5, level=0.8)
