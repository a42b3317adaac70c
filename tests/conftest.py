"""Shared fixtures: synthetic scenes (analytic speckle) and the optional real data in ../shared/data."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

# keep the thread count explicit and stable in tests (CI has 2 cores)
os.environ.setdefault("NUMBA_NUM_THREADS", "2")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(autouse=True, scope="session")
def _simulation_cache(tmp_path_factory):
    """The demo's simulations are cached in a folder of the test session, never in the user's home."""
    if "GRANULAR_DIC_CACHE" not in os.environ:
        os.environ["GRANULAR_DIC_CACHE"] = str(tmp_path_factory.mktemp("simulations"))
    yield


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"shared data folder not found at {DATA}")
    return DATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
