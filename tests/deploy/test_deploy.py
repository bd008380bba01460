"""Tests of the deployable model file and the numpy predictor (pkd_jax.deploy.export)."""
from __future__ import annotations

import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_files import rewrite_npz
from pkd_jax.arms.mtm import MTM_LIMITS
from pkd_jax.core.encoding import encoded_dim
from pkd_jax.core.model import predict_both
from pkd_jax.core.nets import dual_init
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.sampling import sample_q
from pkd_jax.core.types import DualNet
from pkd_jax.deploy import controller as gc
from pkd_jax.deploy.export import FORMAT_VERSION, ModelFileError, export_model, load_model

REV = (True,) * 6


def _member(key, rev=REV, hidden=(30, 30, 30)):
    n = len(rev)
    k1, k2, k3 = jax.random.split(key, 3)
    params = dual_init(k1, (encoded_dim(rev), *hidden, n))
    e = encoded_dim(rev)
    stats = Stats(0.1 * jax.random.normal(k2, (e,)), 0.5 + jax.random.uniform(k2, (e,)),
                  0.2 * jax.random.normal(k3, (n,)), 0.05 + 0.1 * jax.random.uniform(k3, (n,)))
    return params, stats


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    params, stats = _member(jax.random.PRNGKey(0))
    settings, _ = gc.settings_from_dvrk(None)
    path = export_model(tmp_path_factory.mktemp("m") / "pkd.npz", params, stats, REV, MTM_LIMITS, settings,
                        {"arm": "sim", "method": "PKD"})
    return path, params, stats, settings


def test_round_trip_equals_jax(saved):
    path, params, stats, settings = saved
    m = load_model(path)
    assert m.n == 6 and m.meta == {"arm": "sim", "method": "PKD"}
    np.testing.assert_allclose(m.limits.lower, MTM_LIMITS.lower)
    assert m.limits.coupling == MTM_LIMITS.coupling
    np.testing.assert_allclose(m.settings.dq_db, settings.dq_db)
    q = np.asarray(sample_q(jax.random.PRNGKey(1), 64, MTM_LIMITS))
    tp_j, tn_j = (np.asarray(a) for a in predict_both(params, stats, jnp.asarray(q), REV))
    dq = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (64, 6))) * np.asarray(settings.dq_sat)
    u_j = np.asarray(gc.command(tp_j, tn_j, dq, settings))
    for i in range(len(q)):
        tp, tn = m.predict_both(q[i])
        np.testing.assert_allclose(tp, tp_j[i], atol=1e-6, rtol=0)
        np.testing.assert_allclose(tn, tn_j[i], atol=1e-6, rtol=0)
        np.testing.assert_allclose(m.command(q[i], dq[i]), u_j[i], atol=1e-6, rtol=0)
    # against float64 JAX the folded float64 numpy net agrees to rounding
    with jax.enable_x64(True):
        p64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), params)
        s64 = Stats(*(jnp.asarray(x, jnp.float64) for x in stats))
        tp64, _ = predict_both(p64, s64, jnp.asarray(q, jnp.float64), REV)
    np.testing.assert_allclose(m.predict_both(q[0])[0], np.asarray(tp64)[0], atol=1e-12)


def test_tick_uses_change_since_last_tick(saved):
    path, _, _, settings = saved
    m = load_model(path)
    q0 = np.asarray(sample_q(jax.random.PRNGKey(3), 1, MTM_LIMITS))[0]
    q1 = q0 + 10 * np.asarray(settings.dq_sat)  # fast positive motion
    m.reset()
    np.testing.assert_allclose(m.tick(q0), m.command(q0, np.zeros(6)))
    np.testing.assert_allclose(m.tick(q1), m.command(q1, q1 - q0))
    tc, td = m.split(q1)
    np.testing.assert_allclose(m.command(q1, q1 - q0), np.clip(tc + np.asarray(settings.alpha) * td,
                                                               settings.tau_lower, settings.tau_upper))


def test_prismatic_mask_round_trip(tmp_path):
    rev = (True, False, True)
    params, stats = _member(jax.random.PRNGKey(5), rev, hidden=(8,))
    s = gc.make_settings([0.01] * 3, [0.1] * 3, [0.5] * 3, [-5] * 3, [5] * 3)
    from pkd_jax.core.sampling import make_limits
    lim = make_limits([-1, -0.1, -1], [1, 0.1, 1], degrees=False)
    m = load_model(export_model(tmp_path / "p", params, stats, rev, lim, s, {}))
    q = np.array([0.3, 0.05, -0.7])
    want = predict_both(params, stats, jnp.asarray(q), rev)
    np.testing.assert_allclose(m.predict_both(q)[1], np.asarray(want[1]), atol=1e-6)
    assert m.limits.coupling is None


def test_bad_files_raise(saved, tmp_path):
    path = saved[0]
    with pytest.raises(ModelFileError, match=f"format version {FORMAT_VERSION + 1}, this code reads versions 1 and"):
        load_model(rewrite_npz(path, tmp_path / "v3.npz", format_version=np.asarray(FORMAT_VERSION + 1)))
    for name in ("sigma_out", "neg_W2", "gc_alpha", "revolute", "format_version"):
        with pytest.raises(ModelFileError, match=f"missing array '{name}'"):
            load_model(rewrite_npz(path, tmp_path / f"no_{name}.npz", drop=(name,)))
    with pytest.raises(ModelFileError, match="pos_W1"):
        load_model(rewrite_npz(path, tmp_path / "shape.npz", pos_W1=np.zeros((29, 30))))
    with pytest.raises(ModelFileError, match="NaN"):
        load_model(rewrite_npz(path, tmp_path / "nan.npz", mu_in=np.full(12, np.nan)))
    with pytest.raises(ModelFileError, match="pickle"):
        load_model(rewrite_npz(path, tmp_path / "obj.npz", meta_json=np.array([{"a": 1}], dtype=object)))
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ModelFileError, match="npz"):
        load_model(bad)
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "absent.npz")
    assert zipfile.is_zipfile(path)


def test_bad_input_raises(saved):
    m = load_model(saved[0])
    with pytest.raises(ValueError, match=r"q must have shape \(6,\)"):
        m.predict_both(np.zeros(5))
    with pytest.raises(ValueError, match=r"q must have shape \(6,\)"):
        m.command(np.zeros((1, 6)), np.zeros(6))
    with pytest.raises(ValueError, match="q contains NaN"):
        m.command(np.array([0, 0, np.nan, 0, 0, 0]), np.zeros(6))
    with pytest.raises(ValueError, match="dq contains NaN"):
        m.command(np.zeros(6), np.array([0, 0, 0, 0, np.inf, 0]))
    with pytest.raises(ValueError, match="dq must have shape"):
        m.command(np.zeros(6), np.zeros(7))


def test_export_refuses_batched_member(saved, tmp_path):
    _, params, stats, settings = saved
    batched = jax.tree.map(lambda x: jnp.stack([x, x]), params)
    with pytest.raises(ValueError, match="ONE trained member"):
        export_model(tmp_path / "b.npz", batched, stats, REV, MTM_LIMITS, settings, {})
    with pytest.raises(ValueError, match="revolute|joints|outputs|entries"):
        export_model(tmp_path / "r.npz", params, stats, (True,) * 5, MTM_LIMITS, settings, {})
    assert not list(tmp_path.glob("*.npz"))
    assert json.loads(json.dumps(load_model(saved[0]).meta)) == {"arm": "sim", "method": "PKD"}


# ------------------------------------------------------------------ format 2: ensembles, residual
def _theta(key):
    from pkd_jax.teacher.mlse4pol import PTMParams
    k1, k2, k3 = jax.random.split(key, 3)
    return PTMParams(0.05 * jax.random.normal(k1, (10,)), 0.02 * jax.random.normal(k2, (6, 5)),
                     0.02 * jax.random.normal(k3, (6, 5)))


def _stack(members):
    return jax.tree.map(lambda *x: jnp.stack(x), *members)


def test_ensemble_with_ptm_base_equals_jax(tmp_path):
    """A 3-member residual ensemble: numpy = PTM+- + mean of the members' tau+- (JAX), float64."""
    from pkd_jax.deploy.export import export_ensemble
    from pkd_jax.teacher.mlse4pol import ptm_both
    members = [_member(jax.random.PRNGKey(10 + i)) for i in range(3)]
    params, stats = _stack([m[0] for m in members]), _stack([m[1] for m in members])
    theta = _theta(jax.random.PRNGKey(20))
    settings, _ = gc.settings_from_dvrk(None)
    path = export_ensemble(tmp_path / "res_ens", params, stats, REV, MTM_LIMITS, settings, {"method": "residual-ensemble"},
                           base=theta)
    assert path.suffix == ".npz"
    m = load_model(path)
    assert m.members == 3 and m.ptm is not None and m.meta == {"method": "residual-ensemble"}
    q = np.asarray(sample_q(jax.random.PRNGKey(21), 16, MTM_LIMITS), np.float64)
    with jax.enable_x64(True):
        f64 = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), t)
        outs = [predict_both(f64(p), f64(s), jnp.asarray(q), REV) for p, s in members]
        bp, bn = ptm_both(f64(theta), jnp.asarray(q))
        want_p = np.asarray(sum(o[0] for o in outs) / 3 + bp)
        want_n = np.asarray(sum(o[1] for o in outs) / 3 + bn)
    for i in range(len(q)):
        tp, tn = m.predict_both(q[i])
        np.testing.assert_allclose(tp, want_p[i], atol=1e-10, rtol=0)
        np.testing.assert_allclose(tn, want_n[i], atol=1e-10, rtol=0)
    # the PTM part alone: the complex-step gravity term equals jax's jacfwd regressor
    pc, pd = m.ptm_split(q[0])
    np.testing.assert_allclose(pc + pd, np.asarray(bp)[0], atol=1e-12)
    np.testing.assert_allclose(pc - pd, np.asarray(bn)[0], atol=1e-12)


def test_one_member_ensemble_equals_format_1(tmp_path, saved):
    from pkd_jax.deploy.export import export_ensemble
    path1, params, stats, settings = saved
    one = jax.tree.map(lambda x: x[None], (params, stats))
    m2 = load_model(export_ensemble(tmp_path / "one.npz", *one, REV, MTM_LIMITS, settings))
    m1 = load_model(path1)
    assert m2.members == 1 and m2.ptm is None
    q = np.asarray(sample_q(jax.random.PRNGKey(4), 8, MTM_LIMITS))
    for x in q:
        np.testing.assert_allclose(m2.predict_both(x), m1.predict_both(x), atol=1e-12)
    with pytest.raises(ValueError, match="no PTM base"):
        m2.ptm_split(q[0])


def test_format_2_bad_input(tmp_path):
    from pkd_jax.deploy.export import export_ensemble
    members = [_member(jax.random.PRNGKey(30 + i)) for i in range(2)]
    params, stats = _stack([m[0] for m in members]), _stack([m[1] for m in members])
    theta = _theta(jax.random.PRNGKey(31))
    settings, _ = gc.settings_from_dvrk(None)
    with pytest.raises(ValueError, match="leading member axis"):
        export_ensemble(tmp_path / "x.npz", *members[0], REV, MTM_LIMITS, settings)
    with pytest.raises(ValueError, match="basis 'dh7'"):
        export_ensemble(tmp_path / "x.npz", params, stats, REV, MTM_LIMITS, settings, base=theta, basis="dh7")
    with pytest.raises(ModelFileError, match="ptm_theta_g"):
        export_ensemble(tmp_path / "x.npz", params, stats, REV, MTM_LIMITS, settings,
                        base=theta._replace(theta_g=jnp.zeros(9)))
    with pytest.raises(ModelFileError, match="ptm_theta_pos"):
        export_ensemble(tmp_path / "x.npz", params, stats, REV, MTM_LIMITS, settings,
                        base=theta._replace(theta_pos=jnp.full((6, 5), jnp.nan)))
    path = export_ensemble(tmp_path / "ok.npz", params, stats, REV, MTM_LIMITS, settings, base=theta)
    z = dict(np.load(path, allow_pickle=False))
    for drop, msg in (("ptm_theta_neg", "PTM base incomplete"), ("members", "missing array 'members'")):
        bad = {k: v for k, v in z.items() if k != drop}
        np.savez(tmp_path / "bad.npz", **bad)
        with pytest.raises(ModelFileError, match=msg):
            load_model(tmp_path / "bad.npz")
    for name, value, msg in (("members", np.asarray(3), "pos_W0"), ("mu_in", z["mu_in"][0], "mu_in"),
                             ("format_version", np.asarray(1), "format-2 array")):
        np.savez(tmp_path / "bad.npz", **{**z, name: value})
        with pytest.raises(ModelFileError, match=msg):
            load_model(tmp_path / "bad.npz")


def test_dual_net_layouts_unchanged(saved, tmp_path):
    """Formats 1 and 2 (dual nets) keep their arrays, in their order, next to format 3."""
    from pkd_jax.deploy.export import export_ensemble
    path, params, stats, settings = saved
    common = ["format_version", "n_layers", "revolute", "limits_lower", "limits_upper", "coupling", "coupling_limits",
              "gc_dq_db", "gc_dq_sat", "gc_alpha", "gc_tau_lower", "gc_tau_upper", "gc_period", "meta_json"]
    nets = [f"{t}_{a}{i}" for t in ("pos", "neg") for i in range(4) for a in "Wb"]
    norm = ["mu_in", "sigma_in", "mu_out", "sigma_out"]
    with np.load(path, allow_pickle=False) as z:
        assert z.files == nets + norm + common and int(z["format_version"]) == 1 and z["n_layers"].dtype == np.int64
    two = export_ensemble(tmp_path / "two.npz", *_stack([(params, stats)] * 2), REV, MTM_LIMITS, settings,
                          base=_theta(jax.random.PRNGKey(0)))
    with np.load(two, allow_pickle=False) as z:
        ptm = ["ptm_basis", "ptm_theta_g", "ptm_theta_pos", "ptm_theta_neg"]
        assert z.files == ["members"] + nets + norm + ptm + common and int(z["format_version"]) == 2
    assert FORMAT_VERSION == 3


# ------------------------------------------------------------------ the spread and the calibrated band
# numpy-made members, poses and teachers (no eager JAX op to compile), one row count for every case
# so the float64 JAX references compile once
N_ROWS = 16


def _mlp(rng, sizes, k):
    return [(rng.uniform(-1, 1, (k, a, b)) / np.sqrt(a), rng.uniform(-1, 1, (k, b)) / np.sqrt(a))
            for a, b in zip(sizes[:-1], sizes[1:])]


def _ensemble(k, seed=40, arch="dual"):
    """(params, stats) of k random members with a member axis, float64 numpy."""
    from pkd_jax.core.potential import PotentialNet
    rng = np.random.default_rng(seed)
    e, n = encoded_dim(REV), len(REV)
    if arch == "dual":
        params = DualNet(_mlp(rng, (e, 16, 16, n), k), _mlp(rng, (e, 16, 16, n), k))
    else:
        params = PotentialNet(_mlp(rng, (e, 16, 16, 1), k), _mlp(rng, (e, 16, 16, n), k),
                              _mlp(rng, (e, 16, 16, n), k) if arch == "potential+free" else [])
    stats = Stats(0.1 * rng.normal(size=(k, e)), 0.5 + rng.uniform(size=(k, e)), 0.2 * rng.normal(size=(k, n)),
                  0.05 + 0.1 * rng.uniform(size=(k, n)))
    return params, stats


def _ptm(seed):
    from pkd_jax.teacher.mlse4pol import PTMParams
    rng = np.random.default_rng(seed)
    return PTMParams(0.05 * rng.normal(size=10), 0.02 * rng.normal(size=(6, 5)), 0.02 * rng.normal(size=(6, 5)))


def _poses(seed=50):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.2, 1.2, (N_ROWS, 6)), rng.integers(0, 2, (N_ROWS, 6)).astype(np.float64)


def _f64(tree):
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), tree)


@jax.jit
def _ptm_predict(theta, q, u):
    from pkd_jax.teacher.mlse4pol import ptm_predict
    return ptm_predict(theta, q, u)


def _jax_members(params, stats, q, u, base=None):
    """(K, N, n) every member's tau(q, u), pkd_jax.experiment.results.predict_runs in float64, plus a
    residual model's PTM base."""
    from types import SimpleNamespace

    from pkd_jax.experiment.results import predict_runs
    with jax.enable_x64(True):
        offset = None if base is None else _ptm_predict(_f64(base), jnp.asarray(q), jnp.asarray(u))
        return np.asarray(predict_runs(SimpleNamespace(params=_f64(params), stats=_f64(stats)), jnp.asarray(q),
                                       jnp.asarray(u), REV, offset))


def _teacher_pred(theta, q, u):
    with jax.enable_x64(True):
        return np.asarray(_ptm_predict(_f64(theta), jnp.asarray(q), jnp.asarray(u)))


def _file_spread(m, q, u):
    out = [m.predict_with_spread(qi, ui) for qi, ui in zip(q, u)]
    return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])


def _export(path, params, stats, **kw):
    from pkd_jax.deploy.export import export_ensemble
    settings, _ = gc.settings_from_dvrk(None)
    return export_ensemble(path, params, stats, REV, MTM_LIMITS, settings, kw.pop("meta", None), **kw)


@pytest.mark.parametrize("case", ["members", "members+teacher", "residual, teacher = base", "residual+other teacher",
                                  "potential+free+teacher"])
def test_the_files_spread_is_ensemble_spread_of_the_members(tmp_path, case):
    """NumpyModel.predict_with_spread = uncertainty.ensemble_spread of the JAX members' predictions
    (and of the teacher's), to 1e-5 relative; its torque is exactly the file's mean prediction."""
    from pkd_jax.experiment.uncertainty import ensemble_spread
    params, stats = _ensemble(4, arch="potential+free" if case.startswith("potential") else "dual")
    base = _ptm(60) if case.startswith("residual") else None
    teacher = {"members": None, "residual, teacher = base": base}.get(case, _ptm(61))
    m = load_model(_export(tmp_path / "e.npz", params, stats, base=base, teacher=teacher))
    assert m.members == 4 and m.has_spread and (m.teacher is None) == (teacher is None)
    q, u = _poses()
    preds = _jax_members(params, stats, q, u, base)
    mean, spread = ensemble_spread(preds, None if teacher is None else _teacher_pred(teacher, q, u))
    torque, got = _file_spread(m, q, u)
    np.testing.assert_allclose(torque, mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got, spread, rtol=1e-5, atol=0)
    assert np.all(spread > 1e-3)    # the comparison is of spreads well away from 0
    for qi, ui, ti in zip(q, u, torque):   # the torque is the prediction the loop gets, u picking tau+ / tau-
        tp, tn = m.predict_both(qi)
        np.testing.assert_array_equal(ti, np.where(ui == 1, tp, tn))
    if teacher is not None:   # the gap term is there: the members alone give a smaller spread
        alone = ensemble_spread(preds)[1]
        assert np.all(got >= alone - 1e-9) and np.mean(got > alone + 1e-6) > 0.5


def test_the_calibrated_band_survives_export_and_load(tmp_path):
    """band_scale / band_level round trip; band = torque -+ scale * spread = uncertainty.band."""
    from pkd_jax.experiment.uncertainty import band
    params, stats = _ensemble(3)
    scale = np.array([1.2, 0.8, 2.5, 1.0, 0.0, 3.1])
    m = load_model(_export(tmp_path / "b.npz", params, stats, meta={"row": "ensemble"}, teacher=_ptm(61),
                           band_scale=scale, band_level=0.9))
    np.testing.assert_array_equal(m.band_scale, scale)
    assert m.band_level == 0.9 and m.meta == {"row": "ensemble"}
    q, u = _poses()
    torque, spread = _file_spread(m, q, u)
    lo_want, hi_want = band(torque, spread, scale)
    for i, (qi, ui) in enumerate(zip(q, u)):
        lo, hi = m.band(qi, ui)
        np.testing.assert_allclose(lo, lo_want[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(hi, hi_want[i], rtol=1e-12, atol=1e-12)
        assert lo[4] == hi[4] == torque[i, 4] and np.all(hi[:4] > lo[:4])    # scale 0: no width
    # the extra arrays do not change the prediction
    plain = load_model(_export(tmp_path / "plain.npz", params, stats))
    np.testing.assert_array_equal(plain.predict_both(q[0])[0], m.predict_both(q[0])[0])


def test_one_member_without_a_teacher_has_no_spread(tmp_path):
    from pkd_jax.experiment.uncertainty import GAP_WEIGHT
    params, stats = _ensemble(1)
    settings, _ = gc.settings_from_dvrk(None)
    one = load_model(_export(tmp_path / "one.npz", params, stats))
    single = jax.tree.map(lambda x: x[0], (params, stats))
    v1 = load_model(export_model(tmp_path / "v1.npz", *single, REV, MTM_LIMITS, settings, {}))
    q, u = _poses()
    for m in (one, v1):     # a 1-member ensemble and a format-1 file
        assert not m.has_spread
        with pytest.raises(ValueError, match="one member and no gap teacher"):
            m.predict_with_spread(q[0], u[0])
        with pytest.raises(ValueError, match="no calibrated band_scale"):
            m.band(q[0], u[0])
    with pytest.raises(ModelFileError, match="one member without a gap teacher"):
        _export(tmp_path / "x.npz", params, stats, band_scale=np.ones(6), band_level=0.9)
    # one member with a teacher: the spread is the gap alone, sqrt(GAP_WEIGHT) |tau - teacher|
    mt = load_model(_export(tmp_path / "one_t.npz", params, stats, teacher=_ptm(63)))
    torque, spread = _file_spread(mt, q, u)
    np.testing.assert_allclose(spread, np.sqrt(GAP_WEIGHT) * np.abs(torque - _teacher_pred(_ptm(63), q, u)),
                               rtol=1e-9, atol=1e-12)


def test_a_file_without_the_spread_arrays_still_loads(tmp_path):
    """A file written before the gap teacher and the band existed (those arrays dropped) loads and
    predicts as before; its members alone give the spread."""
    params, stats = _ensemble(3)
    new = _export(tmp_path / "new.npz", params, stats, base=_ptm(1), teacher=_ptm(2), band_scale=np.ones(6),
                  band_level=0.8)
    extra = ("teacher_basis", "teacher_theta_g", "teacher_theta_pos", "teacher_theta_neg", "band_scale", "band_level")
    old = load_model(rewrite_npz(new, tmp_path / "old.npz", drop=extra))
    with np.load(tmp_path / "old.npz") as z:
        assert int(z["format_version"]) == 2 and not set(extra) & set(z.files)
    assert old.teacher is None and old.band_scale is None and old.band_level is None and old.ptm is not None
    m = load_model(new)
    q, u = _poses()
    for qi, ui in zip(q, u):
        np.testing.assert_array_equal(old.predict_both(qi), m.predict_both(qi))
        t_old, s_old = old.predict_with_spread(qi, ui)
        t_new, s_new = m.predict_with_spread(qi, ui)
        np.testing.assert_array_equal(t_old, t_new)
        assert np.all(s_old <= s_new + 1e-12)     # without the gap term


def test_bad_spread_arrays_and_directions_raise(tmp_path):
    params, stats = _ensemble(2)
    with pytest.raises(ValueError, match="band_scale and band_level go together"):
        _export(tmp_path / "x.npz", params, stats, band_scale=np.ones(6))
    for kw, msg in ((dict(band_scale=np.ones(5), band_level=0.9), r"'band_scale' must be 6 numbers"),
                    (dict(band_scale=-np.ones(6), band_level=0.9), "'band_scale' must be finite and >= 0"),
                    (dict(band_scale=np.ones(6), band_level=1.5), r"'band_level' must be a scalar in \(0, 1\)"),
                    (dict(teacher=_ptm(0)._replace(theta_g=np.zeros(9))), "'teacher_theta_g'")):
        with pytest.raises(ModelFileError, match=msg):
            _export(tmp_path / "x.npz", params, stats, **kw)
    assert not (tmp_path / "x.npz").exists()
    path = _export(tmp_path / "ok.npz", params, stats, teacher=_ptm(0), band_scale=np.ones(6), band_level=0.9)
    for drop, msg in (("teacher_theta_neg", "gap teacher incomplete"), ("band_level", "calibrated band incomplete")):
        with pytest.raises(ModelFileError, match=msg):
            load_model(rewrite_npz(path, tmp_path / "bad.npz", drop=(drop,)))
    with pytest.raises(ModelFileError, match="'band_scale' is a format-2 array"):   # format 1: no member axis
        v1 = rewrite_npz(path, tmp_path / "v1.npz", drop=("members", "teacher_basis", "teacher_theta_g", "teacher_theta_pos",
                                                          "teacher_theta_neg"), format_version=np.asarray(1))
        load_model(v1)
    m = load_model(path)
    with pytest.raises(ValueError, match="u must be 0 or 1 per joint"):
        m.predict_with_spread(np.zeros(6), np.full(6, 0.5))
    with pytest.raises(ValueError, match=r"u must have shape \(6,\)"):
        m.band(np.zeros(6), np.ones(5))
    with pytest.raises(ValueError, match="q contains NaN"):
        m.predict_with_spread(np.full(6, np.nan), np.ones(6))
