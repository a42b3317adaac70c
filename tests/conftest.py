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
def demo_experiment(tmp_path_factory):
    """test_pipeline.py's small scene (``SCENE``: 11 particles, 4 piston steps, 432 x 312 px frames), its
    frames and force log, written once for the session: ``(scene, frames, force, folder)``. test_pipeline.py,
    test_cli_inputs.py and test_resume.py read them; a test that changes a file puts it back."""
    from pipeline.demo import demo_scene, write_demo_inputs
    from tests.test_pipeline import SCENE

    d = tmp_path_factory.mktemp("experiment")
    scene = demo_scene(**SCENE)
    frames, force = write_demo_inputs(scene, d)
    return scene, frames, force, d


@pytest.fixture(scope="session")
def demo_full_run(demo_experiment) -> Path:
    """The uninterrupted run of :func:`demo_experiment` with the demo's configuration (``full/run.h5`` in its
    folder): the output the resumed and the distributed runs must equal."""
    from pipeline.demo import demo_config
    from pipeline.run import run_particles

    scene, frames, force, d = demo_experiment
    out = d / "full" / "run.h5"
    run_particles(frames, out, config=demo_config(scene), force=force, progress=False)
    return out


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"shared data folder not found at {DATA}")
    return DATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
