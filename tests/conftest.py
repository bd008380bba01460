import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_platforms", "cpu")

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("PKD_DATA", REPO.parent / "shared" / "data" / "dfnn4gcc"))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real MTM data not found at {DATA} (set PKD_DATA)")
    return DATA
