"""XLA compile options found by trying them (pkd_jax.arms.mjxutil): the MJX programs' CPU option
is set exactly where the running XLA accepts it."""
import jax
import jax.numpy as jnp
import pytest

from pkd_jax.arms import mjxutil


def test_a_made_up_option_is_unknown_and_a_long_standing_one_known():
    assert not mjxutil.compile_option_known("xla_pkd_jax_no_such_option", False)
    assert mjxutil.compile_option_known("xla_backend_optimization_level", 3)


def test_a_known_option_with_a_wrong_value_is_an_error_not_unknown():
    with pytest.raises(jax.errors.JaxRuntimeError, match="not a valid int32"):
        mjxutil.compile_option_known("xla_backend_optimization_level", "three")


def test_mjx_options_are_the_emitters_off_exactly_where_xla_accepts_them():
    opts = mjxutil.mjx_compiler_options()
    if jax.default_backend() != "cpu":
        assert opts is None
        return
    # an independent program: a reduction over a matrix product, compiled with the option
    f = jax.jit(lambda a: jnp.sum(jnp.tanh(a @ a.T), axis=0), compiler_options=mjxutil.FUSION_EMITTERS_OFF)
    a = jnp.arange(12.0, dtype=jnp.float32).reshape(3, 4) / 10
    try:
        out = f(a)
    except jax.errors.JaxRuntimeError as e:
        assert "No such compile option" in str(e)
        assert opts is None
    else:
        assert opts == mjxutil.FUSION_EMITTERS_OFF
        assert jnp.allclose(out, jnp.sum(jnp.tanh(a @ a.T), axis=0), rtol=1e-6)
