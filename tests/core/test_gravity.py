"""The gravity + friction net (pkd_jax.core.gravity): its feature indices, its split into tau_c = g
and tau_d = f, the pairing of the two directions of a visit, its exact dual-net form (the exported
one), the zero output layer and training through make_train under vmap."""
import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.gravity import FRICTION_WIDTH, as_dual, friction_apply, gravity_both, gravity_init, own_features
from pkd_jax.core.losses import masked_loss
from pkd_jax.core.model import ARCHITECTURES, architecture_of, predict_both
from pkd_jax.core.nets import dual_both, mlp_apply, select
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.train import TrainConfig, hyper, init_params, make_train
from pkd_jax.core.types import GravityNet, Samples

REV = (True, False, True)


def test_own_features_index_the_encoding():
    # encode: [sin q1, sin q3, cos q1, cos q3, q2]
    assert own_features(REV).tolist() == [[0, 2], [4, 4], [1, 3]]
    assert own_features((True,) * 6).tolist() == [[k, 6 + k] for k in range(6)]


def test_friction_of_a_joint_sees_its_own_angle_only():
    p = gravity_init(jax.random.PRNGKey(0), REV, (8, 8))
    x = jax.random.normal(jax.random.PRNGKey(1), (4, 5))
    f = friction_apply(p.friction, x, REV)
    x2 = x.at[:, 4].set(7.0)                       # the prismatic joint 2's feature
    f2 = friction_apply(p.friction, x2, REV)
    np.testing.assert_array_equal(f[:, [0, 2]], f2[:, [0, 2]])
    assert float(jnp.max(jnp.abs(f[:, 1] - f2[:, 1]))) > 1e-4
    assert p.friction[0][0].shape == (3, 2, FRICTION_WIDTH) and p.friction[-1][0].shape == (3, FRICTION_WIDTH, 1)


def test_tau_c_is_g_and_tau_d_is_f():
    p = gravity_init(jax.random.PRNGKey(2), REV, (8, 8))
    x = jax.random.normal(jax.random.PRNGKey(3), (6, 5))
    pos, neg = gravity_both(p, x, REV)
    np.testing.assert_allclose((pos + neg) / 2, mlp_apply(p.gravity, x), atol=1e-6)
    np.testing.assert_allclose((pos - neg) / 2, friction_apply(p.friction, x, REV), atol=1e-6)


def test_a_pair_of_opposite_visits_puts_g_at_their_mean_whatever_f():
    """Output biases only (zero weights): at one q seen after positive motion (torque a) and after
    negative motion (b), the squared loss is least at g = (a + b) / 2 for every f (dL/dg = 0 there),
    and at f = (a - b) / 2."""
    p0 = init_params(jax.random.PRNGKey(4), TrainConfig(net="gravity+friction", revolute=REV, hidden=(4,),
                                                        zero_output_layer=True))
    stats = Stats(jnp.zeros(5), jnp.ones(5), jnp.zeros(3), jnp.ones(3))
    q = jnp.asarray([[0.3, 0.1, -0.2]] * 2)
    u = jnp.asarray([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    a, b = jnp.asarray([0.5, -1.0, 2.0]), jnp.asarray([0.1, -2.0, 1.0])
    tau = jnp.stack([a, b])
    both = ARCHITECTURES["gravity+friction"].bind(stats, q, REV)

    def loss(bg, bf):
        p = p0._replace(gravity=p0.gravity[:-1] + [(p0.gravity[-1][0], bg)],
                        friction=p0.friction[:-1] + [(p0.friction[-1][0], bf[:, None])])
        return masked_loss("mse", select(u, *both(p)), tau, jnp.ones(2))

    for bf in (jnp.zeros(3), jnp.asarray([3.0, -1.0, 0.7])):
        g_grad = jax.grad(loss, 0)((a + b) / 2, bf)
        np.testing.assert_allclose(g_grad, 0.0, atol=1e-6)
    np.testing.assert_allclose(jax.grad(loss, 1)((a + b) / 2, (a - b) / 2), 0.0, atol=1e-6)
    assert float(loss((a + b) / 2, (a - b) / 2)) < 1e-12


def test_as_dual_is_the_same_function_for_stacked_members():
    ps = jax.vmap(lambda k: gravity_init(k, REV, (7, 5, 4)))(jax.random.split(jax.random.PRNGKey(5), 3))
    ds = as_dual(ps, REV)
    assert len(ds.pos) == 4 and ds.pos[0][0].shape == (3, 5, 7 + 3 * FRICTION_WIDTH)
    x = np.asarray(jax.random.normal(jax.random.PRNGKey(6), (9, 5)), np.float64)
    for m in range(3):
        pm, dm = (jax.tree.map(lambda t: t[m], t) for t in (ps, ds))
        for a, b in zip(gravity_both(pm, jnp.asarray(x, jnp.float32), REV), dual_both(dm, x)):
            np.testing.assert_allclose(np.asarray(a), b, atol=1e-5)
    # pos and neg share their hidden layers
    for (wp, bp), (wn, bn) in zip(ds.pos[:-1], ds.neg[:-1]):
        np.testing.assert_array_equal(wp, wn)


def test_zero_output_layer_starts_at_the_mean_and_training_vmaps():
    cfg = TrainConfig(net="gravity+friction", revolute=REV, hidden=(8, 8), max_epochs=60, patience=60,
                      objective="lfs", loss="mse")
    p = init_params(jax.random.PRNGKey(7), cfg._replace(zero_output_layer=True))
    assert isinstance(p, GravityNet) and architecture_of(p) == "gravity+friction"
    stats = Stats(jnp.zeros(5), jnp.ones(5), jnp.asarray([1.0, 2.0, 3.0]), jnp.ones(3))
    pos, neg = predict_both(p, stats, jnp.zeros((2, 3)), REV)
    np.testing.assert_allclose(pos, [[1.0, 2.0, 3.0]] * 2)
    np.testing.assert_allclose(neg, pos)
    # g + (2u - 1) f data: training fits it, two seeds in one vmapped call
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (2, 200, 3)).astype(np.float32)
    u = rng.integers(0, 2, (2, 200, 3)).astype(np.float32)
    tau = (np.sin(q) + 0.3 * (2 * u - 1) * np.cos(q)).astype(np.float32)
    sys = Samples(*(jnp.asarray(a) for a in (q, u, tau)), jnp.ones((2, 200)))
    train = jax.jit(jax.vmap(make_train(cfg), in_axes=(0, None, 0, None, 0)))
    res = train(jax.random.split(jax.random.PRNGKey(8), 2), hyper(lr=0.01), sys, None, sys)
    tc = np.asarray(res.train_curve)
    assert np.all(tc[:, 59] < 0.5 * tc[:, 0])


def test_loss_gradient_matches_finite_differences():
    """The training loss of the gravity net (its bind, eq. 19's select, the smooth L1 loss) in
    float64: jax.grad against central differences along a random direction of all parameters."""
    with jax.enable_x64(True):
        p = gravity_init(jax.random.PRNGKey(10), REV, (6, 6), jnp.float64)
        stats = Stats(jnp.zeros(5), jnp.ones(5), jnp.zeros(3), jnp.ones(3))
        q = jax.random.uniform(jax.random.PRNGKey(11), (12, 3), jnp.float64, -1.0, 1.0)
        u = (jax.random.uniform(jax.random.PRNGKey(12), (12, 3)) > 0.5).astype(jnp.float64)
        y = jnp.sin(q) + 0.2 * (2 * u - 1)
        both = ARCHITECTURES["gravity+friction"].bind(stats, q, REV)
        loss = lambda prm: masked_loss("smooth_l1", select(u, *both(prm)), y, jnp.ones(12))  # noqa: E731
        leaves, tree = jax.tree.flatten(p)
        d = [jax.random.normal(jax.random.PRNGKey(20 + i), x.shape, jnp.float64) for i, x in enumerate(leaves)]
        step = lambda t: jax.tree.unflatten(tree, [x + t * v for x, v in zip(leaves, d)])  # noqa: E731
        g = jax.grad(loss)(p)
        analytic = sum(float(jnp.sum(a * v)) for a, v in zip(jax.tree.leaves(g), d))
        h = 1e-6
        numeric = (float(loss(step(h))) - float(loss(step(-h)))) / (2 * h)
        assert abs(analytic - numeric) < 1e-6 * max(1.0, abs(numeric))
