import atexit
import importlib.util
import os
import shutil
import sys
import tempfile
import types
from pathlib import Path

import jax
import pytest

# The tests' programs are small and compiled once each: XLA's backend optimisation costs more
# than it saves, so the suite compiles without it (measured: a third less wall on two of the
# slowest tests). Set before the backend starts; an XLA_FLAGS that names the level wins. The
# tests assert behaviour, never one compilation's float32 summation order.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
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
# The one place the shared real-arm data are looked for: $PKD_DATA, else ../shared/data/dfnn4gcc
# beside the repository. Tests reach it through the data_dir fixture (marked needs_data below).
DATA = Path(os.environ.get("PKD_DATA", REPO.parent / "shared" / "data" / "dfnn4gcc"))

# tests/ itself on sys.path, whatever the import mode: the helper modules (model_files,
# synthetic_arm) and this file are imported by name from every subfolder.
if str(Path(__file__).parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).parent))


def cli_error(capsys, main, argv) -> str:
    """The one stderr line of a script's ``main`` on bad ``argv`` (exit status 2 asserted, through
    :func:`pkd_jax.experiment.cli.run_cli` as the script runs it)."""
    from pkd_jax.experiment.cli import run_cli
    capsys.readouterr()
    code = run_cli(main, argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, (code, err)
    return err[0]


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real MTM data not found at {DATA} (set PKD_DATA)")
    return DATA


_SWEEPS: dict[str, types.ModuleType] = {}


def load_sweep(name: str) -> types.ModuleType:
    """sweeps/<name>.py as a module (loaded once per session), without touching sys.path."""
    if name not in _SWEEPS:
        path = REPO / "sweeps" / f"{name}.py"
        spec = importlib.util.spec_from_file_location(f"sweeps_{name}", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod          # dataclasses and pickling look the module up by name
        spec.loader.exec_module(mod)
        _SWEEPS[name] = mod
    return _SWEEPS[name]


@pytest.fixture(scope="session")
def sweep():
    """``sweep("data_efficiency").main([...])``: a script of sweeps/ as a module."""
    return load_sweep


def pytest_collection_modifyitems(config, items):
    """Every test that reads the shared data (through the data_dir fixture) is marked needs_data."""
    for item in items:
        if "data_dir" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.needs_data)
