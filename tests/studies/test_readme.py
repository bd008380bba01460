"""The README's Python examples run as written: the study in two lines (on the shared data, in a
fresh working directory), the 'Python API' block on synthetic samples, the deployed predictor on
an exported model file."""
from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import REPO
from pkd_jax.arms.mtm import MTM_LIMITS
from pkd_jax.core.encoding import encoded_dim
from pkd_jax.core.nets import dual_init
from pkd_jax.core.normalisation import Stats
from pkd_jax.core.sampling import sample_q, sample_u
from pkd_jax.core.types import Samples
from pkd_jax.deploy import controller as gc
from pkd_jax.deploy.export import export_model

README_DATA = "../shared/data/dfnn4gcc"   # how the README names the data folder (from the repository root)


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), flags=re.S)


def block(needle: str) -> str:
    found = [b for b in python_blocks() if needle in b]
    assert len(found) == 1, f"README: {len(found)} python blocks contain {needle!r}"
    return found[0]


def _samples(key, n):
    q = sample_q(key, n, MTM_LIMITS)
    u = sample_u(jax.random.fold_in(key, 1), n, 6)
    return Samples(q, u, jnp.sin(q) + 0.1 * (2 * u - 1), jnp.ones((n,), jnp.float32))


def test_every_python_block_is_exercised():
    """Each README python block is one this file runs (a new block needs a test here)."""
    needles = ("real_arm.run(", "make_train(", "load_model(")
    assert [sum(n in b for n in needles) for b in python_blocks()] == [1] * len(python_blocks())


@pytest.mark.slow
def test_the_study_in_two_lines(data_dir, tmp_path, monkeypatch):
    code = block("real_arm.run(")
    assert README_DATA in code
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(code.replace(README_DATA, str(data_dir)), "README.md", "exec"), ns)
    assert (tmp_path / "results" / "real_quick" / "results.json").is_file()
    assert ns["results"]["selection"]["chosen"]


@pytest.mark.slow
def test_the_python_api_block_on_synthetic_samples():
    sys_, ptm, valid = (_samples(jax.random.PRNGKey(i), n) for i, n in enumerate((40, 200, 20)))
    q, u = valid.q, valid.u
    ns = {"sys": sys_, "ptm": ptm, "valid": valid, "q": q, "u": u}
    exec(compile(block("make_train("), "README.md", "exec"), ns)
    assert ns["tau_hat"].shape == q.shape and np.all(np.isfinite(ns["tau_hat"]))


def test_the_deployed_predictor_block(tmp_path, monkeypatch):
    n = 6
    params = dual_init(jax.random.PRNGKey(0), (encoded_dim((True,) * n), 8, n))
    stats = Stats(jnp.zeros(2 * n), jnp.ones(2 * n), jnp.zeros(n), jnp.ones(n))
    settings, _ = gc.settings_from_dvrk(None)
    monkeypatch.chdir(tmp_path)
    export_model("models/MTML_34863_selected.npz", params, stats, (True,) * n, MTM_LIMITS, settings, {"arm": "x"})
    ns = {"q_measured": np.zeros(n)}
    exec(compile(block("load_model("), "README.md", "exec"), ns)
    assert np.shape(ns["u"]) == (n,) and np.all(np.isfinite(ns["u"]))
