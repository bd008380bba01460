import atexit
import os
import shutil
import tempfile
from pathlib import Path

import jax
import pytest

jax.config.update("jax_platforms", "cpu")

# One XLA compilation cache for this test session (a fresh folder: nothing carries over between
# runs), shared with the CLI tests' subprocesses through the environment: many tests compile the
# same training programs (a study's cells, the same learner in several tests), and compiling is
# most of their time on a 2-core CPU. A cache hit runs the identical executable.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="pkd_jax_xla_cache_")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"]
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.3")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("PKD_DATA", REPO.parent / "shared" / "data" / "dfnn4gcc"))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real MTM data not found at {DATA} (set PKD_DATA)")
    return DATA
