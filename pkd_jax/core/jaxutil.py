"""Small JAX helpers used across the package: tracer test, host-side dtype casts, a per-member
map that suits the backend, one timed compile-and-run, a bounded compile cache under content
keys."""
from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np


def is_tracer(x) -> bool:
    """True under ``jit`` / ``vmap`` / ``grad`` tracing (no concrete value to check or raise on)."""
    return isinstance(x, jax.core.Tracer)


def cast_floats(tree, dtype):
    """Floating ``jax.Array`` leaves of ``tree`` to ``dtype`` through the host (one device_put
    per leaf, no XLA compile per leaf shape); other leaves unchanged."""
    dt = jnp.dtype(dtype)

    def f(x):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
            return jnp.asarray(np.asarray(x).astype(dt))
        return x

    return jax.tree_util.tree_map(f, tree)


def map_members(f: Callable, *trees):
    """``f`` applied to every member (leading axis) of ``trees``, stacked: ``jax.lax.map`` on a
    CPU (one member after another: plain 2-D products, about 3x faster there than the batched
    products of vmap for the dual net's evaluation, docs/performance.md), ``jax.vmap`` on other
    backends. The same numbers either way (each member's arithmetic is unchanged)."""
    if jax.default_backend() == "cpu":
        return jax.lax.map(lambda t: f(*t), trees)
    return jax.vmap(f)(*trees)


def compile_and_run(jitted, *args) -> tuple:
    """(outputs, compile seconds, run seconds) of one call of a jitted function: lowered and
    compiled ahead of time, then run to completion, so the two times are apart."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    t1 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, t1 - t0, time.perf_counter() - t1


class CompileCache:
    """Bounded LRU of compiled functions under hashable content keys (never an object id, and
    holding the objects the key was made from: a function keeps only what it closes over)."""

    def __init__(self, maxsize: int = 8):
        self.maxsize = int(maxsize)
        self._fns: OrderedDict = OrderedDict()

    def get(self, key, build: Callable[[], Callable]) -> Callable:
        fn = self._fns.get(key)
        if fn is None:
            fn = self._fns[key] = build()
            while len(self._fns) > self.maxsize:
                self._fns.popitem(last=False)
        self._fns.move_to_end(key)
        return fn

    def __len__(self) -> int:
        return len(self._fns)


__all__ = ["CompileCache", "cast_floats", "is_tracer"]
