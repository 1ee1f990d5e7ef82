"""Shared fixtures (small expert datasets collected once per session, offline, an isolated alignment cache) and
the `slow` marker on every test under tests/e2e/."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # Two workers on a 2-core machine (the README's `-n 2`): one thread each, for their own torch and for the CLIs
    # they start, so the workers do not fight over the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")

from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def _alignment_cache(tmp_path_factory):
    os.environ["CASIL_CACHE_DIR"] = str(tmp_path_factory.mktemp("alignment_cache"))


@pytest.fixture(scope="session")
def fetch_dataset(tmp_path_factory) -> Path:
    """12 successful Fetch expert episodes (state only) with their prior file and phase file."""
    from lerobot_casil.bench.collect import collect

    root = tmp_path_factory.mktemp("data") / "casil_fetch"
    collect("fetch", 12, root, "local/casil_fetch", seed=0, progress=False)
    return root


@pytest.fixture(scope="session")
def maze_dataset(tmp_path_factory) -> Path:
    """16 successful maze-tour expert episodes (state only) with their prior file and phase file."""
    from lerobot_casil.bench.collect import collect

    root = tmp_path_factory.mktemp("data") / "casil_maze"
    collect("maze", 16, root, "local/casil_maze", seed=0, progress=False)
    return root


def pytest_collection_modifyitems(config, items):
    e2e = Path(__file__).parent / "e2e"
    for item in items:
        if e2e in Path(item.fspath).parents:
            item.add_marker(pytest.mark.slow)
