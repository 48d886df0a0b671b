"""The public API (sitl.runtime.api.Simulator): one vehicle or a fleet, any transports, free ports
reported, calls into the simulation thread, a clean stop with the recording finished."""

from __future__ import annotations

import os
import time

import pytest
import serial

from sitl.core.vehicle import FlightPhase
from sitl.runtime.api import Simulator
from sitl.runtime.participant import UserError

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(autouse=True)
def _xdg(tmp_path, monkeypatch):
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        (tmp_path / name).mkdir()
        monkeypatch.setenv(name, str(tmp_path / name))


def test_one_vehicle_behind_both_transports_reports_where_it_listens(tmp_path):
    from sitl.runtime.recording import read_recording

    with Simulator(transport=("mavlink", "dsp"), speedup=10, record=tmp_path / "one.rrd") as sim:
        link = sim.link
        assert link.robot_id == 1 and link.dsp_port.startswith("/dev/") and os.path.exists(link.dsp_port)
        assert link.mavlink_url == f"udpout:127.0.0.1:{link.mavlink_port}" and link.mavlink_port > 0
        with serial.Serial(link.dsp_port, timeout=0.1):
            pass  # the pty opens
        sim.call(lambda v: v.take_off())
        assert sim.call(lambda v: v.phase) is FlightPhase.TAKING_OFF
        start = sim.call(lambda v: v.steps)
        deadline = time.monotonic() + 30
        while sim.call(lambda v: v.steps) < start + 5:  # the take-off's events go out with the next steps
            assert time.monotonic() < deadline, "the simulator stopped stepping"
            time.sleep(0.05)
    report = sim.stop()  # idempotent: the report again
    assert report is sim.report and report.steps > 0
    assert not sim.running and not os.path.exists(link.dsp_port)
    rec = read_recording(tmp_path / "one.rrd")
    assert not rec.truncated and any("taking_off" in text for _, _, _, text in rec.events())


def test_a_fleet_is_a_parameter_one_link_per_vehicle(tmp_path):
    from sitl.runtime.recording import read_recording

    with Simulator(transport=("mavlink", "dsp"), vehicles=2, speedup=10, record=tmp_path / "fleet.rrd") as sim:
        links = sim.links
        assert [l.robot_id for l in links] == [1, 2]
        assert len({l.dsp_port for l in links}) == 2 and len({l.mavlink_port for l in links}) == 2
        sim.call(lambda v: v.take_off(), robot_id=2)
        assert sim.call(lambda v: (v.robot_id, v.phase), robot_id=2) == (2, FlightPhase.TAKING_OFF)
        assert sim.call(lambda v: v.phase, robot_id=1) is FlightPhase.LANDED
        with pytest.raises(ValueError, match="vehicles 1..2"):
            sim.call(lambda v: None, robot_id=3)
    rec = read_recording(tmp_path / "fleet.rrd")
    assert rec.has_series("z", root="/vehicles/1") and rec.has_series("z", root="/vehicles/2")


def test_lockstep_and_mistakes(tmp_path):
    with Simulator(transport="none", speedup=0, duration_s=5) as sim:
        sim._thread.join(30)  # lockstep: as fast as possible, stops by itself at the duration
    assert sim.stop().steps == 100
    for kwargs, words in (({"transport": "serial"}, "choose from mavlink, dsp, none"),
                          ({"vehicles": 0}, "1 or more vehicles"), ({"speedup": -1}, "must be >= 0"),
                          ({"config": tmp_path / "none.toml"}, "none.toml")):
        with pytest.raises(UserError, match=words):
            Simulator(**kwargs)
    with pytest.raises(UserError):
        Simulator(transport="dsp", dsp_port="/dev/no-such-tty").start()


def test_a_fleet_s_log_lines_name_their_robot_through_robot_tag():
    """The API leaves logging to its user: a handler given RobotTag (and ``%(robot)s`` in its format)
    sees which vehicle each line is about, the transports' own threads included, as ``sitl``'s does."""
    import logging
    import threading

    from sitl.runtime.participant import RobotTag

    lines: list[str] = []
    arrived = threading.Condition()

    class Collect(logging.Handler):
        def emit(self, record):
            with arrived:
                lines.append(self.format(record))
                arrived.notify_all()

    handler = Collect(logging.WARNING)
    handler.addFilter(RobotTag())
    handler.setFormatter(logging.Formatter("%(name)s %(levelname)s: %(robot)s%(message)s"))
    logger = logging.getLogger("sitl")
    logger.addHandler(handler)
    try:
        with Simulator(transport=("dsp",), vehicles=2, speedup=1) as sim:
            fd = os.open(sim.links[1].dsp_port, os.O_RDWR | os.O_NOCTTY)
            try:
                os.write(fd, b"$\x10")  # a frame begun and never finished: vehicle 2's reader refuses it
                with arrived:
                    assert arrived.wait_for(lambda: any("frame refused" in line for line in lines), 30), lines
            finally:
                os.close(fd)
    finally:
        logger.removeHandler(handler)
    refused = [line for line in lines if "frame refused" in line]
    assert refused[0].startswith("sitl.dsp WARNING: robot 2: frame refused"), refused
