"""Format 3 of the model file: the numpy predictor of the potential nets (pkd_jax.deploy.export,
pkd_jax.deploy.numpy_model) equals JAX's predict_both, its potential gradient, and refuses bad files."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_files import rewrite_npz
from pkd_jax.core.encoding import encoded_dim
from pkd_jax.core.model import architecture_of, predict_both
from pkd_jax.core.nets import dual_init
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.potential import PotentialNet, conservative_part, potential_energy, potential_init
from pkd_jax.core.sampling import make_limits
from pkd_jax.deploy.export import export_ensemble, export_model
from pkd_jax.teacher.mlse4pol import PTMParams

REV = (True, True, False, True)            # one prismatic joint: the encoding's pass-through too


def random_stats(key, revolute, dtype):
    e, n = encoded_dim(revolute), len(revolute)
    k = jax.random.split(key, 4)
    return Stats(jax.random.normal(k[0], (e,), dtype) * 0.3, jax.random.uniform(k[1], (e,), dtype, 0.3, 1.5),
                 jax.random.normal(k[2], (n,), dtype) * 0.3, jax.random.uniform(k[3], (n,), dtype, 0.3, 1.5))


MTM6 = (True,) * 6
LIM6 = make_limits([-1.5] * 6, [1.5] * 6, degrees=False)
LIM4 = make_limits([-1.5, -1.5, -0.3, -1.5], [1.5, 1.5, 0.3, 1.5], degrees=False)


def gc_settings(n):
    from pkd_jax.deploy import controller as gc
    return gc.make_settings([0.01] * n, [0.1] * n, [0.6] * n, [-50.0] * n, [50.0] * n)


def stack(trees):
    return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def members(free, revolute, k, seed=0):
    """(params, stats) of k random float32 potential nets, a member axis when k > 1 (None: one
    member, no axis)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), 2 * (k or 1))
    ps = [potential_init(keys[2 * i], revolute, (16, 16), free=free) for i in range(k or 1)]
    ss = [random_stats(keys[2 * i + 1], revolute, jnp.float32) for i in range(k or 1)]
    return (ps[0], ss[0]) if k is None else (stack(ps), stack(ss))


def random_theta(key):
    k = jax.random.split(key, 3)
    return PTMParams(0.05 * jax.random.normal(k[0], (10,)), 0.02 * jax.random.normal(k[1], (6, 5)),
                     0.02 * jax.random.normal(k[2], (6, 5)))


def reference(params, stats, q, revolute, k, theta=None):
    """(tau+, tau-) (N, n) of JAX: predict_both, the mean over k members, + ptm_both(theta);
    jitted (one compile, not one per primitive)."""
    return tuple(np.asarray(x, np.float64) for x in _reference(params, stats, q, revolute, k, theta))


@functools.partial(jax.jit, static_argnums=(3, 4))
def _reference(params, stats, q, revolute, k, theta):
    from pkd_jax.teacher.mlse4pol import ptm_both
    if k is None:
        tp, tn = predict_both(params, stats, q, revolute)
    else:
        tp, tn = jax.vmap(lambda p_, s_: predict_both(p_, s_, q, revolute))(params, stats)
        tp, tn = tp.mean(0), tn.mean(0)
    if theta is not None:
        bp, bn = ptm_both(theta, q)
        tp, tn = tp + bp, tn + bn
    return tp, tn


def f64(tree):
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), tree)


CASES = {   # name: (free, revolute, limits, members (None: export_model), PTM base)
    "potential": (False, REV, LIM4, None, False),
    "potential+free": (True, REV, LIM4, None, False),
    "potential-ensemble": (False, REV, LIM4, 3, False),
    "potential+free-ensemble": (True, MTM6, LIM6, 3, False),
    "potential-residual-ensemble": (False, MTM6, LIM6, 3, True),
    "potential+free-residual-ensemble": (True, MTM6, LIM6, 3, True),
}


def export_case(tmp_path, name):
    from pkd_jax.deploy.export import load_model
    free, rev, lim, k, ptm = CASES[name]
    params, stats = members(free, rev, k, seed=len(name))
    theta = random_theta(jax.random.PRNGKey(7)) if ptm else None
    if k is None:
        path = export_model(tmp_path / name, params, stats, rev, lim, gc_settings(len(rev)), {"case": name})
    else:
        path = export_ensemble(tmp_path / name, params, stats, rev, lim, gc_settings(len(rev)), {"case": name},
                               base=theta)
    return load_model(path), params, stats, theta, path


@pytest.mark.parametrize("name", list(CASES))
def test_format_3_round_trip_equals_jax(tmp_path, name):
    """export -> load: NumpyModel (float64) = pkd_jax.core.model.predict_both (mean over members, +
    PTM), to float32 rounding against JAX float32 and to 1e-10 against JAX float64; the stored
    params / stats are a PotentialNet / Stats that JAX runs to the same torques."""
    from pkd_jax.deploy import controller as gc
    from pkd_jax.deploy.numpy_model import FORMAT_VERSION
    free, rev, lim, k, ptm = CASES[name]
    m, params, stats, theta, path = export_case(tmp_path, name)
    with np.load(path, allow_pickle=False) as z:
        assert int(z["format_version"]) == FORMAT_VERSION == 3 and str(z["arch"]) == architecture_of(params)
        assert int(z["n_layers_free"]) == (3 if free else 0) and ("members" in z.files) == (k is not None)
    assert m.arch == architecture_of(params) and m.members == (k or 1) and (m.ptm is not None) == ptm
    assert isinstance(m.params, PotentialNet) and isinstance(m.stats, Stats) and m.meta == {"case": name}
    for a, b in zip(jax.tree.leaves((m.params, m.stats)), jax.tree.leaves((params, stats))):
        assert a.shape == b.shape and np.array_equal(a, np.asarray(b, np.float64))    # as stored, no fold
    q = np.asarray(jax.random.uniform(jax.random.PRNGKey(3), (12, len(rev)), jnp.float32, lim.lower, lim.upper))
    want32 = reference(params, stats, jnp.asarray(q), rev, k, theta)
    with jax.enable_x64(True):
        want64 = reference(f64(params), f64(stats), jnp.asarray(q, jnp.float64), rev, k,
                           None if theta is None else f64(theta))
    got = np.stack([np.stack(m.predict_both(x)) for x in q], 1)                     # (2, N, n)
    scale = np.abs(want64).max()
    for j in (0, 1):
        np.testing.assert_allclose(got[j], want32[j], rtol=1e-5, atol=1e-5 * scale)
        np.testing.assert_allclose(got[j], want64[j], rtol=1e-10, atol=1e-10 * scale)
    # the loaded params run in JAX (what the drift study stacks) to the same torques
    np.testing.assert_allclose(reference(m.params, m.stats, jnp.asarray(q), rev, k, theta)[0], want32[0],
                               rtol=1e-5, atol=1e-5 * scale)
    # the command (eq. 21-23), tick and reset as for a dual net
    dq = np.asarray(jax.random.normal(jax.random.PRNGKey(4), q.shape)) * 0.05
    with jax.enable_x64(True):
        u = np.asarray(gc.command(*(jnp.asarray(x, jnp.float64) for x in (*want64, dq)), m.settings))
    for i in range(3):
        np.testing.assert_allclose(m.command(q[i], dq[i]), u[i], rtol=1e-9, atol=1e-9 * scale)
    m.reset()
    np.testing.assert_allclose(m.tick(q[0]), m.command(q[0], np.zeros(len(rev))))
    np.testing.assert_allclose(m.tick(q[1]), m.command(q[1], q[1] - q[0]))


@pytest.mark.parametrize("name", ["potential", "potential+free-residual-ensemble"])
def test_format_3_potential_gradient(tmp_path, name):
    """NumpyModel.potential: V equals pkd_jax.core.potential.potential_energy (the members' mean),
    dV/dq equals central differences of that V and JAX's conservative_part; without a free
    part and a PTM base it is the mean of tau+ and tau-."""
    free, rev, lim, k, ptm = CASES[name]
    m, params, stats, theta, _ = export_case(tmp_path, name)
    q = np.random.default_rng(5).uniform(lim.lower, lim.upper, (4, len(rev)))
    with jax.enable_x64(True):
        p64, s64 = f64(params), f64(stats)
        def both(x):
            if k is None:
                return potential_energy(p64, s64, x, rev), conservative_part(p64, s64, x, rev)
            v_, g_ = jax.vmap(lambda p_, s_: (potential_energy(p_, s_, x, rev), conservative_part(p_, s_, x, rev)))(
                p64, s64)
            return v_.mean(0), g_.mean(0)
        v_jax, g_jax = (np.asarray(a) for a in jax.jit(both)(jnp.asarray(q)))
    h, eye = 1e-6, np.eye(len(rev))
    for i, x in enumerate(q):
        v, g = m.potential(x)
        assert v == pytest.approx(float(v_jax[i]), rel=1e-10, abs=1e-12)   # folded normalisation: rounding
        fd = np.array([(m.potential(x + h * e)[0] - m.potential(x - h * e)[0]) / (2 * h) for e in eye])
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(g, g_jax[i], rtol=1e-10, atol=1e-12)
        assert np.abs(g).max() > 1e-2
        if not free and not ptm:
            np.testing.assert_allclose(sum(m.predict_both(x)) / 2, g, rtol=1e-12, atol=1e-12)


def test_format_3_bad_files_and_inputs(tmp_path):
    """Corrupted format-3 files raise ModelFileError naming the array; export refuses
    wrongly batched potential nets."""
    from pkd_jax.deploy.export import ModelFileError, load_model
    _, _, _, _, single = export_case(tmp_path, "potential+free")
    _, _, _, _, ens = export_case(tmp_path, "potential+free-residual-ensemble")
    bad = tmp_path / "bad.npz"
    z1 = dict(np.load(single, allow_pickle=False))
    cases = [   # (source, drop, replace, message)
        (single, ("pot_W0",), {}, "missing array 'pot_W0'"),
        (single, ("n_layers_dir",), {}, "missing array 'n_layers_dir'"),
        (single, ("arch",), {}, "missing array 'arch'"),
        (ens, ("free_b2",), {}, "missing array 'free_b2'"),
        (single, (), {"pot_W1": np.zeros((15, 16))}, "'pot_W1' \\(15, 16\\)"),
        (single, (), {"pot_W2": np.zeros((16, 2)), "pot_b2": np.zeros(2)}, "the pot net outputs 2 values"),
        (single, (), {"dir_b0": np.zeros(15)}, "'dir_b0'"),
        (ens, (), {"dir_W1": z1["dir_W1"]}, "'dir_W1' \\(16, 16\\) / 'dir_b1' \\(3, 16\\)"),
        (single, (), {"arch": np.asarray("lagrangian")}, "'arch' must be one of"),
        (single, (), {"arch": np.asarray(1)}, "'arch' must be one of"),
        (single, (), {"arch": np.asarray("potential")}, "'n_layers_free' is 3 for 'arch' 'potential'"),
        (single, (), {"n_layers_pot": np.asarray(0)}, "'n_layers_pot' must be an integer scalar >= 1"),
        (single, (), {"n_layers_pot": np.asarray(2)}, "the pot net outputs 16 values, V is a scalar"),
        (single, (), {"pot_W3": np.zeros((1, 1)), "pot_b3": np.zeros(1)}, "'pot_W3' present but 'n_layers_pot' is 3"),
        (single, (), {"free_b1": np.full(16, np.nan)}, "'free_b1' contains NaN or inf"),
        (single, (), {"n_layers": np.asarray(3)}, "'n_layers' is a dual-net array"),
        (single, (), {"mu_in": np.zeros((1, 7))}, "'mu_in' must have shape \\(7,\\)"),
        (single, (), {"ptm_basis": np.asarray("mtm")}, "'ptm_basis' needs 'members'"),
        (ens, ("ptm_theta_g",), {}, "PTM base incomplete"),
        (ens, (), {"members": np.asarray(2)}, "'pot_W0'"),
        (single, (), {"format_version": np.asarray(4)}, "format version 4, this code reads versions 1 and 2"),
    ]
    for src, drop, replace, msg in cases:
        with pytest.raises(ModelFileError, match=msg):
            load_model(rewrite_npz(src, bad, drop, **replace))
    params, stats = members(True, REV, 2)
    with pytest.raises(ValueError, match="ONE trained member"):
        export_model(tmp_path / "m.npz", params, stats, REV, LIM4, gc_settings(4))
    with pytest.raises(ValueError, match="leading member axis"):
        export_ensemble(tmp_path / "e.npz", *members(True, REV, None), REV, LIM4, gc_settings(4))
    with pytest.raises(ValueError, match="'pot_W0' .* width 12"):        # nets for 4 joints, a 6-joint mask
        export_ensemble(tmp_path / "r.npz", params, stats, MTM6, LIM6, gc_settings(6))
    with pytest.raises(ValueError, match="no potential"):
        dual = dual_init(jax.random.PRNGKey(0), (encoded_dim(REV), 8, len(REV)))
        load_model(export_model(tmp_path / "d.npz", dual, members(True, REV, None)[1], REV, LIM4,
                                gc_settings(4))).potential(np.zeros(4))
    assert not any((tmp_path / f).exists() for f in ("m.npz", "e.npz", "r.npz"))
