"""Tests of the deployable model file and the numpy predictor (pkd_jax.deploy.export)."""
from __future__ import annotations

import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.deploy import controller as gc
from pkd_jax.deploy.export import FORMAT_VERSION, ModelFileError, export_model, load_model
from pkd_jax.core.encoding import encoded_dim
from pkd_jax.core.model import predict_both
from pkd_jax.core.nets import dual_init
from pkd_jax.core.normalisation import Stats
from pkd_jax.arms.mtm import MTM_LIMITS
from pkd_jax.core.sampling import sample_q
from model_files import rewrite_npz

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
        f64 = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), t)  # noqa: E731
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
