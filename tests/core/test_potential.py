"""The potential nets (pkd_jax.core.potential): gradient-field structure, the direction part, the
training loss's gradients, vmap, what they can and cannot fit, and the unchanged dual path
(their model file, format 3: tests/deploy/test_potential_export.py)."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pkd_jax.core.encoding import encode, encoded_dim
from pkd_jax.core.losses import masked_loss
from pkd_jax.core.metrics import rrmse
from pkd_jax.core.model import ARCHITECTURES, architecture_of, predict, predict_both
from pkd_jax.core.nets import dual_both, dual_init, l2_norm, mlp_apply, select
from pkd_jax.core.normalisation import Stats, normalise_in, normalise_out
from pkd_jax.core.potential import PotentialNet, conservative_part, direction_part, potential_energy, potential_init
from pkd_jax.core.sampling import make_limits, sample_u
from pkd_jax.core.train import TrainConfig, config_record, hyper, init_params, make_stepper, make_train
from pkd_jax.core.types import Samples
from pkd_jax.teacher.mlse4pol import PTMParams, ptm_predict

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
        tau_c = lambda z: conservative_part(p, st, z, REV)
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
            step = lambda sign: jax.tree.map(lambda a, b: a + sign * h * b, p, v)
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


FIT = dict(objective="lfs", max_epochs=300, patience=300)   # the default hidden widths (30, 30, 30)
KEYS = jax.random.split(jax.random.PRNGKey(0), 2)


def runner(cfg, batched=True):
    """jit(train to epoch ``until``), ``until`` traced (make_stepper), so one compile serves a
    few epochs and the full training; LfS, lr 0.06; vmapped over (key, train, valid)."""
    st, hp = make_stepper(cfg), hyper(lr=0.06)
    run = lambda k, s, v, until: st.finish(st.advance(st.start(k, hp, s, None, v), hp, s, None, v, until))
    return jax.jit(jax.vmap(run, in_axes=(0, 0, 0, None)) if batched else run)


def field_errors(cfg, res, te):
    """(gravity RRMSE over joints 2-6 (joint 1 carries none), rotation RRMSE over joints 1-2)."""
    pred = jax.jit(jax.vmap(lambda p, s, q, u: predict(p, s, q, u, cfg.revolute)))(res.params, res.stats, te.q, te.u)
    g, r = (np.asarray(rrmse(pred[i], te.tau[i], te.mask[i])) for i in range(2))
    return float(g[1:].mean()), float(r[:2].mean())


@pytest.mark.slow
def test_dual_path_unchanged_and_the_dual_net_fits_a_rotation(fields):
    """The default net is the dual net (no config record); trained in stages (make_stepper, the
    epoch bound traced) it trains as one make_train call does (5 epochs: the same stop and best
    epochs, params within 5e-5: the two programs may sum in another order); its validation loss
    falls over 20 epochs; after 300 epochs it fits the rotational field (measured RRMSE 0.03;
    gravity 0.27)."""
    assert TrainConfig().net == "dual" and config_record(TrainConfig(net="dual")) == {}
    tr, va, te = fields
    cfg = TrainConfig(**FIT)
    run = runner(cfg)
    few = run(KEYS, tr, va, 5)
    one = jax.jit(jax.vmap(make_train(cfg._replace(max_epochs=5)), in_axes=(0, None, 0, None, 0)))(
        KEYS, hyper(lr=0.06), tr, None, va)
    assert isinstance(few.params, type(init_params(KEYS[0], cfg)))
    np.testing.assert_array_equal(few.stop_epoch, one.stop_epoch)
    np.testing.assert_array_equal(few.best_epoch, one.best_epoch)
    for a, b in zip(jax.tree.leaves(few.params), jax.tree.leaves(one.params)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=5e-5)
    twenty = run(KEYS, tr, va, 20)
    for i in range(2):
        assert int(twenty.stop_epoch[i]) == 20
        curve = np.asarray(twenty.valid_curve[i, :20])
        assert np.all(np.isfinite(curve)) and int(twenty.best_epoch[i]) > 0 and curve.min() < curve[0], curve
    grav, rot = field_errors(cfg, run(KEYS, tr, va, cfg.max_epochs), te)
    print("dual: gravity", grav, "rotation", rot)
    assert rot < 0.2


@pytest.mark.slow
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
