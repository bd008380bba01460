"""The potential nets (pkd_jax.core.potential): gradient-field structure, the direction part, the
training loss's gradients, vmap, what they can and cannot fit, and the unchanged dual path."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.deploy.export import export_ensemble, export_model
from pkd_jax.core.encoding import encode, encoded_dim
from pkd_jax.core.losses import masked_loss
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.model import ARCHITECTURES, architecture_of, predict, predict_both
from pkd_jax.core.nets import dual_both, dual_init, l2_norm, mlp_apply, select
from pkd_jax.core.normalisation import Stats, normalise_in, normalise_out
from pkd_jax.core.potential import (PotentialNet, conservative_part, direction_part, potential_energy,
                               potential_init)
from pkd_jax.core.sampling import make_limits, sample_u
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_predict
from pkd_jax.core.train import TrainConfig, config_record, hyper, init_params, make_stepper, make_train
from pkd_jax.core.types import Samples
from model_files import rewrite_npz

REV = (True, True, False, True)            # one prismatic joint: the encoding's pass-through too
LIM = make_limits([-40, -14, -34, -80, -85, -40], [40, 45, 34, 190, 175, 40], (1, 2), -11, 41)


def random_stats(key, revolute, dtype):
    e, n = encoded_dim(revolute), len(revolute)
    k = jax.random.split(key, 4)
    return Stats(jax.random.normal(k[0], (e,), dtype) * 0.3, jax.random.uniform(k[1], (e,), dtype, 0.3, 1.5),
                 jax.random.normal(k[2], (n,), dtype) * 0.3, jax.random.uniform(k[3], (n,), dtype, 0.3, 1.5))


@functools.cache
def setup64(free):
    """(params, stats, q (5, n)) in float64 (call inside ``jax.enable_x64``)."""
    p = potential_init(jax.random.PRNGKey(0), REV, (16, 16), free=free, dtype=jnp.float64)
    return p, random_stats(jax.random.PRNGKey(1), REV, jnp.float64), \
        jax.random.uniform(jax.random.PRNGKey(2), (5, len(REV)), jnp.float64, -1.5, 1.5)


def jacobians(f, q):
    return jax.jit(jax.vmap(jax.jacfwd(f)))(q)


def asymmetry(jac):
    """max |J - J^T| / max |J| of a stack of Jacobians."""
    return float(jnp.max(jnp.abs(jac - jnp.swapaxes(jac, -1, -2))) / jnp.max(jnp.abs(jac)))


def test_conservative_part_is_a_curl_free_gradient_of_v():
    with jax.enable_x64(True):
        p, st, q = setup64(free=False)
        tau_c = lambda z: conservative_part(p, st, z, REV)  # noqa: E731
        jac = jacobians(tau_c, q)
        assert asymmetry(jac) < 1e-12                            # the Hessian of V
        # d tau_c / dq is not trivially 0 (a ReLU V would give that), the dual net's is not symmetric
        assert float(jnp.max(jnp.abs(jac))) > 1e-3
        d = dual_init(jax.random.PRNGKey(3), (encoded_dim(REV), 16, 16, len(REV)), jnp.float64)
        assert asymmetry(jacobians(lambda z: dual_both(d, normalise_in(st, encode(z, REV)))[0], q)) > 0.1
        # tau_c = dV/dq through the encoding and the input normalisation: central differences of V
        v = jax.jit(lambda z: potential_energy(p, st, z, REV))
        h, eye = 1e-6, jnp.eye(len(REV))
        fd = jnp.stack([(v(q + h * eye[j]) - v(q - h * eye[j])) / (2 * h) for j in range(len(REV))], -1)
        np.testing.assert_allclose(tau_c(q), fd, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("free", [False, True])
def test_direction_part_splits_tau_plus_and_minus(free):
    with jax.enable_x64(True):
        p, st, q = setup64(free)
        pos, neg = predict_both(p, st, q, REV)
        d = direction_part(p, st, q, REV)
        np.testing.assert_allclose(pos - neg, 2 * d, rtol=1e-12, atol=1e-12)
        mid = (pos + neg) / 2 - conservative_part(p, st, q, REV)     # the free part f, or 0
        if free:
            f = st.sigma_out * mlp_apply(p.free, normalise_in(st, encode(q, REV)))
            np.testing.assert_allclose(mid, f, rtol=1e-10, atol=1e-12)
            assert float(jnp.max(jnp.abs(mid))) > 1e-3
        else:
            np.testing.assert_allclose(mid, 0.0, atol=1e-12)
        u = (jax.random.uniform(jax.random.PRNGKey(4), q.shape) > 0.5).astype(q.dtype)
        np.testing.assert_allclose(predict(p, st, q, u, REV),
                                   conservative_part(p, st, q, REV) + mid + (2 * u - 1) * d, rtol=1e-10, atol=1e-12)
        assert architecture_of(p) == ("potential+free" if free else "potential")


def data_loss(net, revolute, stats, s, l2, loss="smooth_l1"):
    """The LfS training loss of :func:`pkd_jax.core.train.make_stepper` (eq. 17), from public pieces."""
    both, y = ARCHITECTURES[net].bind(stats, s.q, revolute), normalise_out(stats, s.tau)
    return lambda p: masked_loss(loss, select(s.u, *both(p)), y, s.mask) + l2 * l2_norm(p)


def test_training_loss_gradient_matches_finite_differences():
    """jax.grad of the loss of potential+free (V, d and f; through dV/dq: second derivatives of
    V) against central differences along random directions in parameter space, float64."""
    with jax.enable_x64(True):
        p, st, q = setup64(free=True)
        u = (jax.random.uniform(jax.random.PRNGKey(4), q.shape) > 0.5).astype(q.dtype)
        tau = jax.random.normal(jax.random.PRNGKey(5), q.shape, jnp.float64)
        f = data_loss("potential+free", REV, st, Samples(q, u, tau, jnp.ones(len(q))), 1e-2)
        g, f = jax.jit(jax.grad(f))(p), jax.jit(f)
        h, leaves, tree = 1e-6, *jax.tree.flatten(p)
        for i in range(3):
            ks = jax.random.split(jax.random.PRNGKey(10 + i), len(leaves))
            v = jax.tree.unflatten(tree, [jax.random.normal(k, a.shape, jnp.float64) for k, a in zip(ks, leaves)])
            step = lambda sign: jax.tree.map(lambda a, b: a + sign * h * b, p, v)  # noqa: E731
            fd = (f(step(1.0)) - f(step(-1.0))) / (2 * h)
            an = sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(v)))
            assert abs(float(fd - an)) < 1e-7 * max(1.0, abs(float(an))), (float(fd), float(an))


def test_l2_norm_covers_every_weight_and_no_bias():
    with jax.enable_x64(True):
        p = setup64(free=True)[0]
        expected = sum(float(jnp.sum(w ** 2)) for net in (p.potential, p.direction, p.free) for w, _ in net)
        assert float(l2_norm(p)) == pytest.approx(expected, rel=1e-12)
        assert float(l2_norm(PotentialNet(*[[(w, b + 5.0) for w, b in net] for net in p]))) == pytest.approx(expected)
        assert float(l2_norm(setup64(free=False)[0])) < expected      # no free part


SIZES = (200, 60, 500)   # train, valid, test


@jax.jit
def two_fields():
    """q, u, tau (2, N, 6) of two fields, q uniform in the MTM's joint box, u random: [0] MTM
    gravity, the teacher of eq. 20 with zero polynomial parts (g dpsi/dq theta_g, a conservative
    field); [1] tau = [q2, -q1, 0, ...] with (q1, q2) uniform on the disk of radius 0.6:
    tangential on the boundary, so its L2 projection onto gradient fields is 0 and any
    potential net has RRMSE >= 1 on joints 1-2."""
    n = sum(SIZES)
    kq, ku, kr, ka, kt = jax.random.split(jax.random.PRNGKey(10), 5)
    q = jax.random.uniform(kq, (2, n, 6), jnp.float32, LIM.lower, LIM.upper)
    u = sample_u(ku, 2 * n, 6).reshape(2, n, 6)
    theta = PTMParams(jax.random.normal(kt, (10,)) * 0.05, jnp.zeros((6, 5)), jnp.zeros((6, 5)))
    r, a = 0.6 * jnp.sqrt(jax.random.uniform(kr, (n,))), 2 * jnp.pi * jax.random.uniform(ka, (n,))
    q = q.at[1, :, 0].set(r * jnp.cos(a)).at[1, :, 1].set(r * jnp.sin(a))
    rot = jnp.zeros((n, 6)).at[:, 0].set(q[1, :, 1]).at[:, 1].set(-q[1, :, 0])
    return q, u, jnp.stack([ptm_predict(theta, q[0], u[0]), rot])


@pytest.fixture(scope="module")
def fields():
    """(train, valid, test) :class:`Samples` of :func:`two_fields`, the fields on a member axis."""
    q, u, tau = two_fields()
    cut = np.cumsum((0,) + SIZES)
    return tuple(Samples(q[:, i:j], u[:, i:j], tau[:, i:j], jnp.ones((2, j - i))) for i, j in zip(cut[:-1], cut[1:]))


FIT = dict(method="lfs", max_epochs=300, patience=300)   # the default hidden widths (30, 30, 30)
KEYS = jax.random.split(jax.random.PRNGKey(0), 2)


def runner(cfg, batched=True):
    """jit(train to epoch ``until``), ``until`` traced (make_stepper), so one compile serves a
    few epochs and the full training; LfS, lr 0.06; vmapped over (key, train, valid)."""
    st, hp = make_stepper(cfg), hyper(lr=0.06)
    run = lambda k, s, v, until: st.finish(st.advance(st.start(k, hp, s, None, v), hp, s, None, v, until))  # noqa: E731
    return jax.jit(jax.vmap(run, in_axes=(0, 0, 0, None)) if batched else run)


def field_errors(cfg, res, te):
    """(gravity RRMSE over joints 2-6 (joint 1 carries none), rotation RRMSE over joints 1-2)."""
    pred = jax.jit(jax.vmap(lambda p, s, q, u: predict(p, s, q, u, cfg.revolute)))(res.params, res.stats, te.q, te.u)
    g, r = (np.asarray(rrmse(pred[i], te.tau[i], te.mask[i])) for i in range(2))
    return float(g[1:].mean()), float(r[:2].mean())


def checksum(res, i):
    a = [np.asarray(x[i], np.float64) for x in jax.tree.leaves(res.params)]
    return [sum(x.sum() for x in a), sum(np.abs(x).sum() for x in a), float(res.valid_curve[i, int(res.best_epoch[i])])]


def test_dual_path_unchanged_and_the_dual_net_fits_a_rotation(fields):
    """The default net ("dual") trains exactly the nets of the code before the potential nets
    (reference numbers from that code, CPU float32, after 20 epochs); after 300 epochs it fits
    the rotational field (measured RRMSE 0.03; gravity 0.27)."""
    assert TrainConfig().net == "dual" and config_record(TrainConfig(net="dual")) == {}
    tr, va, te = fields
    cfg = TrainConfig(**FIT)
    run = runner(cfg)
    few = run(KEYS, tr, va, 20)
    ref = [(-252.94468152581248, 850.9187469125027, 0.07716062664985657),
           (-263.3473706537334, 678.4384544190543, 0.010813708417117596)]
    for i in range(2):
        assert (int(few.stop_epoch[i]), int(few.best_epoch[i])) == (20, 19)
        np.testing.assert_allclose(checksum(few, i), ref[i], rtol=1e-5)
    grav, rot = field_errors(cfg, run(KEYS, tr, va, cfg.max_epochs), te)
    print("dual: gravity", grav, "rotation", rot)
    assert rot < 0.2


def test_potential_net_vmap_and_fits(fields):
    """vmap of 2 trainings == 2 single trainings after 5 epochs (stop and best epochs; params
    within 5e-5: float32 sums run in another order when batched and Adam's normalised steps
    carry that into the params: measured 6e-6 here, 1.3e-5 for the dual net after one epoch;
    later, through ReLU kinks, the two runs part, by 0.1-0.4 at epoch 20 for both nets, while
    seeds differ by O(0.1) from the start); after 300 epochs the potential net fits MTM gravity
    (measured RRMSE 0.20, the dual net 0.27) and stays at the floor 1 on the rotation
    (measured 1.04)."""
    tr, va, te = fields
    cfg = TrainConfig(net="potential", **FIT)
    run, single = runner(cfg), runner(cfg, batched=False)
    few = run(KEYS, tr, va, 5)
    for i in range(2):
        s = single(KEYS[i], *(jax.tree.map(lambda x: x[i], d) for d in (tr, va)), 5)
        assert int(few.stop_epoch[i]) == int(s.stop_epoch) == 5 and int(few.best_epoch[i]) == int(s.best_epoch)
        for a, b in zip(jax.tree.leaves(few.params), jax.tree.leaves(s.params)):
            np.testing.assert_allclose(a[i], b, rtol=1e-5, atol=5e-5)
    assert isinstance(few.params, PotentialNet) and few.params.potential[0][0].shape[0] == 2
    # the loss the training ran (epoch 0, initial params) is data_loss
    loss0 = jax.jit(jax.vmap(lambda k, st, d: data_loss(cfg.net, cfg.revolute, st, d, 0.0)(init_params(k, cfg))))
    np.testing.assert_allclose(few.train_curve[:, 0], loss0(KEYS, few.stats, tr), rtol=1e-6)
    grav, rot = field_errors(cfg, run(KEYS, tr, va, cfg.max_epochs), te)
    print("potential: gravity", grav, "rotation", rot)
    assert grav < 0.3
    assert rot > 0.9               # the floor of any gradient field: 1


def test_config_checks():
    with pytest.raises(ValueError, match="TrainConfig.net"):
        make_train(TrainConfig(net="lagrangian"))
    with pytest.raises(ValueError, match="zero_output_layer"):
        make_train(TrainConfig(net="potential", zero_output_layer=True))


# ------------------------------------------------------ format 3: the numpy predictor of potential nets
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


def test_registry_entries():
    from pkd_jax.experiment.learners import learner, learners
    names = {"potential": "potential", "potential-PKD": "potential", "potential+free": "potential+free",
             "potential+free-PKD": "potential+free"}
    for name, net in names.items():
        ln = learner(name)
        assert dict(ln.flags) == {"net": net} and ln.row_names(True) == {"base": name}
        assert ln.objective == ("pkd" if name.endswith("-PKD") else "lfs")
        assert ln in learners(True) and ln not in learners(False)


def test_every_architecture_inits_and_names_itself():
    with jax.enable_x64(True):
        for name, arch in ARCHITECTURES.items():
            p = arch.init(jax.random.PRNGKey(0), REV, (16, 16), jnp.float64)
            assert architecture_of(p) == name and all(x.dtype == jnp.float64 for x in jax.tree.leaves(p))
        cfg = TrainConfig(revolute=REV, hidden=(16, 16))
        for a, b in zip(jax.tree.leaves(init_params(jax.random.PRNGKey(0), cfg)),
                        jax.tree.leaves(dual_init(jax.random.PRNGKey(0), (encoded_dim(REV), 16, 16, len(REV))))):
            assert np.array_equal(a, b)       # the default init is the paper's dual init, bit for bit
