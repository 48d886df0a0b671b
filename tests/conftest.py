"""Shared test set-up: one BLAS thread, and no test touches the user's home config."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads (see README)

import pytest


@pytest.fixture(autouse=True)
def _isolated_xdg(tmp_path_factory, monkeypatch):
    """Rerun's CLI and SDK keep config and analytics under XDG folders: point them at a temp dir."""
    base = tmp_path_factory.getbasetemp() / "xdg"
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        path = base / name.lower()
        path.mkdir(parents=True, exist_ok=True)
        monkeypatch.setenv(name, str(path))
    monkeypatch.setenv("RERUN_STRICT", "0")
