import os

import matplotlib
import pytest

matplotlib.use("Agg")
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(autouse=True)
def _mesh_cache(tmp_path_factory, monkeypatch):
    """Meshes cached per test session, never in the user's home."""
    cache = tmp_path_factory.getbasetemp() / "mesh-cache"
    monkeypatch.setenv("FIPY_RAFTS_CACHE", str(cache))
