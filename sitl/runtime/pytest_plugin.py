"""pytest fixtures for testing ground software against a simulated HERO (plugin ``hero_sitl``).

Installed with hero-sitl and loaded by pytest on its own (the ``pytest11`` entry
point), so a ground-software project's tests just ask for the fixtures:

``sitl_mavlink``
    A running :class:`~sitl.runtime.api.Simulator` behind MAVLink, listening on a
    free UDP port of 127.0.0.1: connect with ``sitl_mavlink.link.mavlink_url``
    (``udpout:127.0.0.1:PORT`` for pymavlink).
``sitl_dsp``
    A running simulator behind the DSP serial protocol on a fresh
    pseudo-terminal: open ``sitl_dsp.link.dsp_port`` (``/dev/pts/N``).
``sitl_simulator``
    A factory: ``sitl_simulator(transport=("mavlink", "dsp"), speedup=0, ...)``
    takes :class:`~sitl.runtime.api.Simulator`'s arguments and returns it
    started; every simulator it made is stopped after the test.

Every simulator a fixture starts records the flight (an .rrd file in the test's
temporary folder). When the test fails the recording is kept -- copied to
``--sitl-recordings DIR`` (default ``sitl-recordings/`` in the rootdir) and
named in the test's report -- so the failure can be replayed in Rerun
(``rerun FILE.rrd``) or plotted (``sitl-tools plot FILE.rrd``); when it passes
it is dropped, unless ``--sitl-keep-recordings``. ``--sitl-no-record`` turns
recording off. Loading the plugin sets ``MAVLINK20=1`` (unless set) before the
tests import pymavlink: the vehicle answers MAVLink 2 only.

The pace is ``--sitl-speedup X`` (default 10: protocol timeouts run on wall
time, so a client's own timeouts hold); a test's ``@pytest.mark.sitl(...)``
passes keyword arguments to the simulators of its fixtures, e.g.
``@pytest.mark.sitl(flavour="ardupilot", speedup=1)``.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

from sitl.runtime.api import Simulator

__all__ = ["sitl_simulator", "sitl_mavlink", "sitl_dsp"]

os.environ.setdefault("MAVLINK20", "1")  # before the tests import pymavlink: the vehicle speaks MAVLink 2

_REPORTS = pytest.StashKey[dict]()


def pytest_addoption(parser) -> None:
    group = parser.getgroup("hero-sitl", "simulated HERO helicopter (hero-sitl)")
    group.addoption("--sitl-speedup", type=float, default=10.0, metavar="X",
                    help="pace of the fixtures' simulators (default 10; 0 = lockstep)")
    group.addoption("--sitl-recordings", default=None, metavar="DIR",
                    help="where the recordings of failed tests are kept (default: sitl-recordings/ in the rootdir)")
    group.addoption("--sitl-keep-recordings", action="store_true",
                    help="keep the recordings of passing tests too")
    group.addoption("--sitl-no-record", action="store_true", help="do not record the simulated flights")


def pytest_configure(config) -> None:
    config.addinivalue_line("markers", "sitl(**kwargs): arguments for the hero-sitl fixtures' Simulator")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    item.stash.setdefault(_REPORTS, {})[report.when] = report


def _failed(node) -> bool:
    reports = node.stash.get(_REPORTS, {})
    return any(r.failed for r in reports.values())


class _Factory:
    """Starts simulators for one test; stops them and keeps or drops their recordings after it."""

    def __init__(self, request, tmp_path: Path) -> None:
        self.request = request
        self.tmp_path = tmp_path
        self.started: list[Simulator] = []

    def __call__(self, **kwargs) -> Simulator:
        opts = self.request.config.option
        marker = self.request.node.get_closest_marker("sitl")
        settings = {"speedup": opts.sitl_speedup, **(marker.kwargs if marker else {}), **kwargs}
        if not opts.sitl_no_record and "record" not in settings:
            settings["record"] = self.tmp_path / f"hero-sitl-{len(self.started) + 1}.rrd"
        sim = Simulator(**settings)
        self.started.append(sim)
        return sim.start()

    def finish(self) -> None:
        errors = []
        for sim in self.started:
            try:
                sim.stop()
            except Exception as exc:  # reported after every simulator is stopped
                errors.append(exc)
        self._recordings()
        if errors:
            raise errors[0]

    def _recordings(self) -> None:
        node, opts = self.request.node, self.request.config.option
        files = [s.record for s in self.started if s.record is not None and s.record.exists()]
        if not files:
            return
        if _failed(node) or opts.sitl_keep_recordings:
            target = Path(opts.sitl_recordings or Path(self.request.config.rootpath) / "sitl-recordings")
            target.mkdir(parents=True, exist_ok=True)
            stem = re.sub(r"[^\w.-]+", "_", node.nodeid)[-120:]
            kept = []
            for k, f in enumerate(files, 1):
                dest = target / (f"{stem}.rrd" if len(files) == 1 else f"{stem}-{k}.rrd")
                shutil.copyfile(f, dest)
                kept.append(str(dest))
            node.add_report_section("teardown", "hero-sitl", "recording kept: " + ", ".join(kept))
        for f in files:
            f.unlink(missing_ok=True)


@pytest.fixture
def sitl_simulator(request, tmp_path):
    """Factory of started simulators (keyword arguments of :class:`~sitl.runtime.api.Simulator`)."""
    factory = _Factory(request, tmp_path)
    yield factory
    factory.finish()


@pytest.fixture
def sitl_mavlink(sitl_simulator) -> Simulator:
    """A running simulator behind MAVLink on a free UDP port: ``sitl_mavlink.link.mavlink_url``."""
    return sitl_simulator(transport="mavlink")


@pytest.fixture
def sitl_dsp(sitl_simulator) -> Simulator:
    """A running simulator behind the DSP protocol on a pseudo-terminal: ``sitl_dsp.link.dsp_port``."""
    return sitl_simulator(transport="dsp")
