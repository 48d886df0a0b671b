"""Shared test set-up: one BLAS thread, no test touches the user's home config, and the
constants and factories the vehicle, flight and DSP tests share.

Tests import the helpers by name (``from conftest import HOME, make_vehicle,
run_until``): pytest puts ``tests/`` on the path, and this module is loaded
once, before any test module.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads (see README)

import pytest

from model.units import Home

HOME = Home(37.4106, -6.0023, 0.0)
"""Where every test vehicle starts: the source's test field (lat, lon in degrees, alt in m)."""

WAIT_S = 10.0
"""Wall seconds: the bound of every wait on a condition in the tests with threads, ports or processes."""


def make_config(model="marvin", capacity=None, **sim):
    """The default configuration with ``[sim] model`` (and other ``[sim]`` keys) and, if given, the buffer capacity."""
    from sitl.runtime.config import Config

    config = Config().override("sim", model=model, **sim)
    return config if capacity is None else config.override("dsp", buffer_capacity=capacity)


def make_vehicle(model="marvin", capacity=None, *, config=None, **sim):
    """A vehicle on the ground at :data:`HOME`: from ``config``, or from :func:`make_config`'s arguments."""
    from sitl.runtime.simulation import build_vehicle

    return build_vehicle(config if config is not None else make_config(model, capacity, **sim), home=HOME)


def run_until(vehicle, condition, timeout_s):
    """Step ``vehicle`` in lockstep until ``condition(vehicle)``; its events on the way.

    Fails if ``timeout_s`` of simulated time pass first.
    """
    deadline = vehicle.time_s + timeout_s
    events = []
    while not condition(vehicle):
        assert vehicle.time_s < deadline, f"condition not met within {timeout_s} s simulated"
        vehicle.step()
        events += vehicle.take_events()
    return events


@pytest.fixture(autouse=True)
def _isolated_xdg(tmp_path_factory, monkeypatch):
    """Rerun's CLI and SDK keep config and analytics under XDG folders: point them at a temp dir."""
    base = tmp_path_factory.getbasetemp() / "xdg"
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        path = base / name.lower()
        path.mkdir(parents=True, exist_ok=True)
        monkeypatch.setenv(name, str(path))
    monkeypatch.setenv("RERUN_STRICT", "0")
