"""MAVProxy (pinned, in the test extra), scripted on its standard input: load a waypoint file,
change mode, arm, take off, fly the mission to its end, land -- the ArduPilot flavour it is made for."""

from __future__ import annotations

import os
import queue
import re
import shutil
import subprocess
import threading
import time
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from mavlink_support import HOME, geo, running, wait_until

from protocol.mavlink.dialect import mavlink as mav
from sitl.core.vehicle import FlightPhase

MAVPROXY = shutil.which("mavproxy.py")


def _test_extra_installed_but_mavproxy() -> bool:
    """Whether every other package of the ``test`` extra is installed (so a missing MAVProxy is a broken install)."""
    pyproject = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())
    others = [re.split(r"[<>=!~\[ ]", req, maxsplit=1)[0] for req in pyproject["project"]["optional-dependencies"]["test"]]
    others = [name for name in others if name.lower() != "mavproxy"]
    try:
        for name in others:
            metadata.version(name)
    except metadata.PackageNotFoundError:
        return False
    return True


@pytest.fixture(autouse=True)
def _mavproxy_present():
    """MAVProxy missing: a failure where the test extra is installed (CI), a skip elsewhere."""
    if MAVPROXY is None:
        if _test_extra_installed_but_mavproxy():
            pytest.fail("MAVProxy is missing although the test extra is installed: pip install 'hero-sitl[test]'")
        pytest.skip("MAVProxy (pip install 'hero-sitl[test]') is not installed")


class MavProxy:
    """mavproxy.py as a child process: commands on its stdin, its output watched line by line."""

    def __init__(self, master: str, home_dir) -> None:
        env = dict(os.environ, HOME=str(home_dir), MAVLINK20="1")
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master={master}", "--no-state", "--nowait", "--source-system=255",
             "--default-modules=link,wp,mode,arm,cmdlong,param,misc"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
            cwd=str(home_dir))
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout: float) -> str:
        """Wait for an output line matching ``pattern`` (regular expression)."""
        rx = re.compile(pattern)
        for line in self.seen:
            if rx.search(line):
                self.seen.remove(line)
                return line
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"MAVProxy never printed {pattern!r}; last lines: {self.seen[-15:]}")
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if rx.search(line):
                return line
            self.seen.append(line)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=5)


def _waypoint_file(path) -> int:
    """A QGC WPL 110 file: home, take-off, waypoints with a speed change in between; the item count."""
    lines = ["QGC WPL 110"]

    def add(cmd, frame, p1=0.0, p2=0.0, p3=0.0, p4=0.0, lat=0.0, lon=0.0, alt=0.0):
        seq = len(lines) - 1
        lines.append("\t".join(str(v) for v in (seq, int(seq == 0), frame, cmd, p1, p2, p3, p4,
                                                f"{lat:.7f}", f"{lon:.7f}", f"{alt:.6f}", 1)))

    add(mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_GLOBAL, lat=HOME.lat_deg, lon=HOME.lon_deg, alt=HOME.alt_m)
    add(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, alt=5.0)
    for i, (north, east) in enumerate([(10, 0), (10, 10), (0, 10)]):
        lat, lon = (v / 1e7 for v in geo(HOME, north, east))
        add(mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, lat=lat, lon=lon, alt=5.0)
        if i == 0:
            add(mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, p1=1, p2=2.0, p3=-1)
    path.write_text("\n".join(lines) + "\n")
    return len(lines) - 1


def test_mavproxy_scripted_flight(tmp_path):
    wp_file = tmp_path / "square.txt"
    count = _waypoint_file(wp_file)
    with running(flavour="ardupilot", speedup=10) as sim:
        proxy = MavProxy(f"udpout:127.0.0.1:{sim.port()}", tmp_path)
        try:
            proxy.expect(r"online system 1|Detected vehicle 1", 30)
            proxy.expect(r"Received \d+ parameters", 30)

            proxy.send(f"wp load {wp_file}")
            proxy.expect(rf"Loaded {count} waypoint", 10)
            proxy.expect(r"MISSION_ACK: TYPE_MISSION: ACCEPTED", 20)
            assert sim.link(lambda link: len(link.executor.items)) == count
            proxy.send("wp list")
            proxy.expect(rf"Requesting {count} waypoints", 10)

            proxy.send("mode guided")
            proxy.expect(r"Mode GUIDED", 10)
            proxy.send("arm throttle")
            proxy.expect(r"ARMED", 10)
            assert sim.probe(lambda v: v.armed)
            proxy.send("takeoff 5")
            proxy.expect(r"NAV_TAKEOFF: ACCEPTED", 10)
            wait_until(lambda: sim.probe(lambda v: v.phase is FlightPhase.FLYING), 30, what="take-off")

            proxy.send("mode auto")
            proxy.expect(r"Mode AUTO", 10)
            proxy.expect(r"Mission finished", 60)
            assert sim.link(lambda link: link.executor.state) == mav.MISSION_STATE_COMPLETE
            x, y, _ = sim.probe(lambda v: v.airframe.outputs()[:3])
            assert abs(x) < 1000 and abs(y + 10_000) < 1000  # at the last waypoint (0 m N, 10 m E)

            proxy.send("mode land")
            proxy.expect(r"Mode LAND", 10)
            proxy.expect(r"DISARMED", 60)
            assert sim.probe(lambda v: (v.phase, v.armed)) == (FlightPhase.LANDED, False)
        finally:
            proxy.close()
