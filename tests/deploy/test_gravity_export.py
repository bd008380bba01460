"""A gravity + friction net (pkd_jax.core.gravity) exported: the file holds its exact dual-net form,
and the numpy predictor gives JAX's tau+- and the command at rest, for one member and an ensemble."""
import jax
import jax.numpy as jnp
import numpy as np

from pkd_jax.core.encoding import encoded_dim
from pkd_jax.core.gravity import gravity_init
from pkd_jax.core.model import predict_both
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.sampling import make_limits
from pkd_jax.deploy import controller as gc
from pkd_jax.deploy.export import export_ensemble, export_model
from pkd_jax.deploy.numpy_model import load_model

REV = (True, True, False, True)
LIM = make_limits([-1.5, -1.5, -0.3, -1.5], [1.5, 1.5, 0.3, 1.5], degrees=False)


def stats_of(key):
    e, n = encoded_dim(REV), len(REV)
    k = jax.random.split(key, 4)
    return Stats(jax.random.normal(k[0], (e,)) * 0.3, jax.random.uniform(k[1], (e,), minval=0.3, maxval=1.5),
                 jax.random.normal(k[2], (n,)) * 0.3, jax.random.uniform(k[3], (n,), minval=0.3, maxval=1.5))


def test_gravity_net_file_predicts_as_jax(tmp_path):
    settings = gc.make_settings([0.01] * 4, [0.1] * 4, [0.6] * 4, [-50.0] * 4, [50.0] * 4)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    members = [gravity_init(k, REV, (8, 8, 8)) for k in keys]
    stats = [stats_of(jax.random.fold_in(k, 1)) for k in keys]
    q = np.asarray(jax.random.uniform(jax.random.PRNGKey(9), (5, 4), minval=-1.0, maxval=1.0), np.float64)
    jax_both = [predict_both(p, s, jnp.asarray(q, jnp.float32), REV) for p, s in zip(members, stats)]
    one = load_model(export_model(tmp_path / "one.npz", members[0], stats[0], REV, LIM, settings))
    stacked = lambda trees: jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *trees)  # noqa: E731
    ens = load_model(export_ensemble(tmp_path / "ens.npz", stacked(members), stacked(stats), REV, LIM, settings))
    for i, qi in enumerate(q):
        pos, neg = one.predict_both(qi)
        np.testing.assert_allclose(pos, np.asarray(jax_both[0][0][i]), atol=1e-5)
        np.testing.assert_allclose(neg, np.asarray(jax_both[0][1][i]), atol=1e-5)
        mean = [np.mean([np.asarray(b[d][i]) for b in jax_both], 0) for d in (0, 1)]
        epos, eneg = ens.predict_both(qi)
        np.testing.assert_allclose(epos, mean[0], atol=1e-5)
        np.testing.assert_allclose(eneg, mean[1], atol=1e-5)
        # at rest the command is the mean of the two directions
        np.testing.assert_allclose(np.asarray(gc.command(epos, eneg, np.zeros(4), settings)), (mean[0] + mean[1]) / 2,
                                   atol=1e-5)
