import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pkd_jax.core.encoding import decode, encode, encoded_dim, unwrap
from pkd_jax.core.normalisation import denormalise_out, fit_stats, normalise_in, normalise_out


def test_encode_known_values_and_order():
    q = jnp.array([[0.0, np.pi / 2, np.pi]])
    x = encode(q, (True, True, True))
    np.testing.assert_allclose(x, [[0, 1, 0, 1, 0, -1]], atol=1e-7)


def test_prismatic_joints_pass_through():
    q = jnp.array([[0.3, 0.25, -1.0]])
    x = encode(q, (True, False, True))
    assert encoded_dim((True, False, True)) == 5 and x.shape == (1, 5)
    np.testing.assert_allclose(x[0], [np.sin(0.3), np.sin(-1.0), np.cos(0.3), np.cos(-1.0), 0.25], atol=1e-7)
    np.testing.assert_allclose(decode(np.asarray(x), (True, False, True)), q, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-189.0, 79.0), min_size=6, max_size=6))
def test_decode_unwraps_into_the_joint_range(qdeg):
    # MTML joint 4 spans -190..80 deg: atan2 alone would return angles above 80 for -190..-180
    lower = np.radians([-40, -14, -34, -190, -85, -40])
    q = np.radians(np.clip(qdeg, np.degrees(lower) + 1, None))[None]
    x = np.asarray(encode(jnp.asarray(q), (True,) * 6), np.float64)
    np.testing.assert_allclose(decode(x, (True,) * 6, lower), q, atol=1e-6)


def test_unwrap_of_joint4_below_minus_180():
    q = np.radians(-185.0)
    wrapped = np.arctan2(np.sin(q), np.cos(q))
    assert wrapped > 0
    np.testing.assert_allclose(unwrap(wrapped, np.radians(-190.0)), q)


def test_decode_rejects_wrong_width():
    with pytest.raises(ValueError, match="encoded width"):
        decode(np.zeros((2, 11)), (True,) * 6)
    with pytest.raises(ValueError, match="revolute mask"):
        encode(jnp.zeros((2, 5)), (True,) * 6)


def test_masked_stats_equal_unpadded_stats_and_round_trip():
    rng = np.random.default_rng(0)
    x, y = rng.normal(2, 3, (50, 4)), rng.normal(-1, 0.5, (50, 2))
    xp = np.concatenate([x, rng.normal(100, 1, (20, 4))])
    yp = np.concatenate([y, rng.normal(100, 1, (20, 2))])
    mask = np.r_[np.ones(50), np.zeros(20)]
    s = fit_stats(jnp.asarray(xp), jnp.asarray(yp), jnp.asarray(mask))
    np.testing.assert_allclose(s.mu_in, x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(s.sigma_in, x.std(0), rtol=1e-5)
    np.testing.assert_allclose(s.mu_out, y.mean(0), rtol=1e-5)
    z = normalise_in(s, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(z).mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(z).std(0), 1, atol=1e-5)
    # eq. 14 is the inverse of eq. 13: na * sigma + mu
    np.testing.assert_allclose(denormalise_out(s, normalise_out(s, jnp.asarray(y))), y, rtol=1e-5, atol=1e-6)


def test_ablation_flags_give_identity_and_constant_columns_do_not_blow_up():
    x = jnp.array([[1.0, 5.0], [3.0, 5.0]])
    y = jnp.array([[2.0], [4.0]])
    s = fit_stats(x, y, jnp.ones(2), normalise_inputs=False)
    np.testing.assert_allclose(normalise_in(s, x), x)
    assert float(s.sigma_out[0]) == pytest.approx(1.0)  # std of (2, 4) is 1
    s = fit_stats(x, y, jnp.ones(2))
    assert np.all(np.isfinite(np.asarray(normalise_in(s, x))))
    assert float(s.sigma_in[1]) == 1.0
