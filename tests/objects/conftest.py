import pytest


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    """Every object test builds into its own cache (CoACD parts, benchmarks, mesh time caps)."""
    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", str(tmp_path / "cache"))
