"""Fleets in one process: members fly as they would alone, separation events, one recording, the CLI.

In-process fleets run in lockstep; the ``sitl --count`` tests run the real
process behind real ptys and UDP sockets with real clients (the Bridge tool,
pymavlink, MAVSDK).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

from fleet_support import SITL, Process
from model.units import Home
from sitl.core.errors import DspError, ErrorCode
from sitl.core.events import Crashed, ErrorInjected, PhaseChanged
from sitl.core.separation import Collision, NearMiss
from sitl.core.vehicle import FlightPhase, Waypoint
from sitl.runtime.config import Config, FleetSettings, MavlinkSettings, SerialSettings
from sitl.runtime.fleet import Fleet, build_fleet, fleet_homes
from sitl.runtime.fleet_cli import vehicle_mavlink_settings, vehicle_serial_settings
from sitl.runtime.participant import Participant, UserError
from sitl.runtime.separation import EncounterKind, SeparationMonitor
from sitl.runtime.simulation import Simulation, build_vehicle

BASE = Home(37.4106, -6.0023, 12.0)


class Script(Participant):
    """Takes off at once and queues ``waypoints`` (model frame mm of its own vehicle); keeps the events."""

    name = "script"

    def __init__(self, waypoints=()):
        self.waypoints = list(waypoints)
        self.events = []
        self.positions = []

    def start(self, sim):
        sim.vehicle.take_off()
        for wp in self.waypoints:
            sim.vehicle.push_waypoint(wp)

    def after_step(self, sim, events):
        self.events.extend(events)
        self.positions.append(sim.vehicle.airframe.outputs())


def _config(count, spacing, **fleet):
    config = Config().override("fleet", count=count, spacing_m=spacing, **fleet)
    return (config.override("wind", speed_m_s=3.0, turbulence="light")  # the seeds matter
            .override("sensors", gps_position_noise_mm=200.0))


def test_homes_are_spread_towards_the_east_or_listed():
    homes = fleet_homes(FleetSettings(count=3, spacing_m=20.0), BASE)
    assert homes[0] == BASE
    for k, h in enumerate(homes):
        x, y, z = BASE.to_model(h.lat_deg, h.lon_deg, 0.0)
        assert (x, -y / 1e3, h.alt_m) == (pytest.approx(0.0, abs=1e-6), pytest.approx(20.0 * k), BASE.alt_m)
    listed = FleetSettings(count=2, homes=(37.0, -6.0, 1.0, 37.001, -6.0, 2.0))
    assert fleet_homes(listed, BASE) == [Home(37.0, -6.0, 1.0), Home(37.001, -6.0, 2.0)]
    with pytest.raises(ValueError, match="homes must list 2"):
        FleetSettings(count=2, homes=(37.0, -6.0, 1.0))
    with pytest.raises(ValueError, match="near_miss_m must be >= collision_m"):
        FleetSettings(near_miss_m=1.0, collision_m=2.0)


def test_each_member_flies_exactly_as_it_would_alone():
    config = _config(3, 30.0)
    legs = [[Waypoint(8000.0, 0.0, 3000.0, 0.0)], [Waypoint(0.0, 6000.0, 4000.0, 0.0)],
            [Waypoint(-5000.0, -5000.0, 3000.0, 0.0)]]
    members = build_fleet(config, base_home=BASE, first_id=7)
    scripts = [Script(w) for w in legs]
    report = Fleet(members, None, [[s] for s in scripts], duration_s=20.0).run()
    assert report.steps == 400
    assert [m.robot_id for m in members] == [7, 8, 9]
    for k, (member, script) in enumerate(zip(members, scripts)):
        alone_cfg = config.override("sim", seed=config.sim.seed + k)
        alone = build_vehicle(alone_cfg, home=member.vehicle.home, robot_id=7 + k)
        solo = Script(legs[k])
        Simulation(alone, None, [solo], duration_s=20.0).run()
        assert solo.positions == script.positions  # bit for bit
        assert [type(e) for e in solo.events] == [type(e) for e in script.events]
        assert not any(isinstance(e, (NearMiss, Collision)) for e in script.events)
    # and the seeds differ between members: their gusts are not the same
    assert scripts[0].positions[100][3] != scripts[2].positions[100][3]


def test_separation_monitor_is_edge_triggered_with_hysteresis():
    mon = SeparationMonitor(3, near_miss_m=5.0, collision_m=1.8)
    still = np.zeros((3, 3))
    far = np.array([[0.0, 0, 0], [100, 0, 0], [200, 0, 0]])
    assert mon.update(far, still) == []
    near = far.copy()
    near[1] = (4.0, 0, 0)
    (e,) = mon.update(near, still)
    assert (e.kind, e.a, e.b, e.distance_m) == (EncounterKind.NEAR_MISS, 0, 1, pytest.approx(4.0))
    assert mon.update(near, still) == []                      # still near: said once
    near[1] = (5.5, 0, 0)
    assert mon.update(near, still) == []                      # within the hysteresis band: not re-armed
    near[1] = (4.5, 0, 0)
    assert mon.update(near, still) == []
    near[1] = (6.5, 0, 0)
    assert mon.update(near, still) == []                      # beyond 1.2 x 5 m: re-armed
    near[1] = (4.9, 0, 0)
    assert [x.kind for x in mon.update(near, still)] == [EncounterKind.NEAR_MISS]
    vel = np.array([[0.0, 0, 0], [-2.0, 0, 0], [0, 0, 0]])
    near[1] = (1.0, 0, 0)
    (c,) = mon.update(near, vel)
    assert c.kind is EncounterKind.COLLISION and c.closing_speed_m_s == pytest.approx(2.0)
    assert mon.update(near, vel) == []                        # a collision is reported once per pair
    assert mon.min_separation_m.tolist() == [pytest.approx(1.0), pytest.approx(1.0), pytest.approx(100.0)]  # 2: 100 m from 1 at first


def test_a_vehicle_flown_into_another_gives_a_near_miss_then_a_collision_on_both(tmp_path):
    from sitl.runtime.fleet_recording import MIN_SEPARATION, FleetRecorder
    from sitl.runtime.recording import read_recording

    config = Config().override("fleet", count=2, spacing_m=12.0)
    members = build_fleet(config, base_home=BASE)
    # robot 1 flies East to robot 2's hover point (12 m East = model y -12000 mm); robot 2 hovers there
    scripts = [Script([Waypoint(0.0, -12_000.0, 3000.0, 0.0, speed_mm_s=1000.0)]), Script()]
    recorder = FleetRecorder(tmp_path / "fleet.rrd")
    Fleet(members, None, [[s] for s in scripts], [recorder], duration_s=40.0).run()
    for me, other, script in ((1, 2, scripts[0]), (2, 1, scripts[1])):
        near = [e for e in script.events if isinstance(e, NearMiss)]
        hits = [e for e in script.events if isinstance(e, Collision)]
        crash = [e for e in script.events if isinstance(e, Crashed)]
        assert len(near) == 1 and len(hits) == 1 and len(crash) == 1, script.events
        assert near[0].other_id == other and hits[0].other_id == other == crash[0].other_id
        assert near[0].time_ms < hits[0].time_ms == crash[0].time_ms
        assert hits[0].distance_m < 1.8 < near[0].distance_m < 5.0
        assert crash[0].impact_mm_s == hits[0].closing_speed_m_s * 1000.0 > 0  # the DSP says it in error 23
        # a collision is a crash: motors off, it falls from its 3 m, landed once down, every command
        # refused (error 24) from then on
        down = [e for e in script.events if isinstance(e, PhaseChanged) and e.new == FlightPhase.LANDED.value]
        assert len(down) == 1 and down[0].time_ms > crash[0].time_ms, down
        vehicle = members[me - 1].vehicle
        assert vehicle.crashed and vehicle.phase is FlightPhase.LANDED and not vehicle.armed
        with pytest.raises(DspError) as refused:
            vehicle.push_waypoint(Waypoint(0.0, 0.0, 3000.0, 0.0))
        assert refused.value.code == ErrorCode.REFUSED_CRASHED
    rec = read_recording(tmp_path / "fleet.rrd")
    texts = [text for _, _, level, text in rec.events("separation")]
    assert any(t.startswith("near miss: robots 1 and 2") for t in texts)
    assert any(t.startswith("collision: robots 1 and 2") for t in texts)
    t, mins = rec.scalars(MIN_SEPARATION)
    assert mins[0] == pytest.approx(12.0, abs=1e-6) and mins.min() < 1.8
    for rid in (1, 2):
        t, x = rec.series("x", root=f"/vehicles/{rid}")
        assert x.shape == (801,)
        assert rec.has(f"/vehicles/{rid}/inputs") and rec.has(f"/vehicles/{rid}/outputs/rotor")
        assert rec.has(f"/vehicles/{rid}/world/helicopter", "Transform3D:translation")
        assert f"/vehicles/{rid}/events/vehicle" in rec.entities()
        said = [text for _, source, _, text in rec.events("vehicle", root=f"/vehicles/{rid}")]
        assert said[0].startswith("recording started") and said[-1].startswith("recording finished")
    # each helicopter moves in its own frame; its world sits at its home in the common (first home's) frame
    t1, y1 = rec.series("y", root="/vehicles/1")
    pos = rec.temporal["/vehicles/1/world/helicopter"]["Transform3D:translation"].values
    assert np.asarray(pos[-1]).ravel()[1] == pytest.approx(y1[-1], abs=1e-4)
    strips = rec.temporal["/vehicles/1/world/trail"]["LineStrips3D:strips"].values
    flown = np.concatenate([np.asarray(s, dtype=float).reshape(-1, 3) for s in strips])
    assert flown[:, 1].min() == pytest.approx(y1.min(), abs=1e-3)  # the trail goes where robot 1 went
    home2 = np.asarray(rec.static["/vehicles/2/world"]["Transform3D:translation"][0]).ravel()
    np.testing.assert_allclose(home2, [0.0, -12.0, 0.0], atol=1e-4)
    # plotted per vehicle (its id in each figure's name), and the fleet's tracks in one frame
    from tools.plot import fleet_roots, plot_recording

    assert fleet_roots(rec) == ["/vehicles/1", "/vehicles/2"]
    notes = []
    written = {w.name for w in plot_recording(tmp_path / "fleet.rrd", tmp_path / "figs", notes=notes.append)}
    assert {f"vehicle_{rid}_{name}.png" for rid in (1, 2) for name in ("inputs", "positions", "ground_track")} <= written
    assert "fleet.png" in written and not any(n.startswith("no figure") for n in notes), notes


def _chunks(path) -> tuple[int, bool]:
    """The file's chunks, and whether it ends with its chunk index (Rerun warns when it does not)."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        chunks = sum(1 for _ in RrdReader(path).stream())
    return chunks, not any("no footer" in str(w.message) for w in said)


def test_a_paced_fleet_file_is_written_footer_less_and_compacted_at_close(tmp_path, monkeypatch):
    """As the single vehicle's: a paced run's second-by-second chunks (each held in the footer's index
    in memory until the file closes) are rewritten in large chunks at close; a file too large to
    compact in memory is left as written, and both read back the same."""
    from sitl.runtime.clock import make_clock
    from sitl.runtime.fleet_recording import FleetRecorder
    from sitl.runtime.recording import read_recording
    from sitl.runtime.recording import recorder as recorder_module

    def fly(name: str):
        members = build_fleet(Config().override("fleet", count=2), base_home=BASE)
        recorder = FleetRecorder(tmp_path / name, flush_interval_s=0.05)
        Fleet(members, make_clock(0.05, 40.0), [[Script()], [Script()]], [recorder], duration_s=8.0).run()
        assert recorder.error is None
        return tmp_path / name

    compacted = fly("compacted.rrd")
    monkeypatch.setattr(recorder_module, "COMPACT_MAX_BYTES", 0)
    as_written = fly("as_written.rrd")
    (n_compacted, indexed), (n_written, written_indexed) = _chunks(compacted), _chunks(as_written)
    assert n_compacted < n_written / 2 and indexed and not written_indexed
    for path in (compacted, as_written):
        t, z = read_recording(path).series("z", root="/vehicles/2")
        assert t[-1] == pytest.approx(8.0) and len(t) == 161


def test_per_vehicle_mavlink_settings_follow_px4_and_ardupilot():
    s = MavlinkSettings(endpoints=("udp:127.0.0.1:14550", "udpin:0.0.0.0:14540", "tcpin:127.0.0.1:5760",
                                   "udpin:127.0.0.1:0", "tcp:127.0.0.1:5000"))
    assert vehicle_mavlink_settings(s, 2).endpoints == (
        "udpout:127.0.0.1:14550", "udpin:0.0.0.0:14542", "tcpin:127.0.0.1:5762", "udpin:127.0.0.1:0",
        "tcpout:127.0.0.1:5000")
    with pytest.raises(UserError, match="serial device cannot be shared"):
        vehicle_mavlink_settings(MavlinkSettings(endpoints=("/dev/ttyUSB0:57600",)), 1)
    with pytest.raises(UserError, match="port 65536"):
        vehicle_mavlink_settings(MavlinkSettings(endpoints=("udpin:127.0.0.1:65535",)), 1)
    with pytest.raises(UserError, match="use --port pty"):
        vehicle_serial_settings(SerialSettings(port="/dev/ttyUSB0"), 0)


@pytest.mark.parametrize("args, message", [
    (["--count", "0"], "count must be 1..255"),
    (["--id", "254", "--count", "3"], "robot ids would reach 256"),
    (["--count", "2", "--transport", "dsp", "--port", "/dev/ttyS0"], "use --port pty"),
    (["--count", "2", "--spacing", "-1"], "spacing_m must be"),
    (["--count", "3", "--spacing", "1e5"], "200 km from the first; the fleet's common frame spans 100 km"),
    (["--config", "far.toml"], "home 2 is 556 km from the first"),
    (["--count", "2", "--home", "37", "-6", "-20000"], "home altitude -20000.0 m is not within [-1000, 10000]"),
    (["--count", "2", "--transport", "mavlink", "/dev/ttyUSB0"], "cannot be shared"),
    (["--count", "2", "--transport", "mavlink", "--state", "fleet.json"], "--state keeps one vehicle's"),
    (["--count", "2", "--transport", "mavlink", "--state", "fleet.json", "--wipe"], "--state keeps one vehicle's"),
    (["--config", "homes.toml", "--spacing", "20"], "--spacing: the homes are listed in [fleet] homes"),
    (["--config", "homes.toml", "--home", "37.0", "-6.0", "0"], "--home: the homes are listed in [fleet] homes"),
])
def test_fleet_usage_errors_are_one_line_and_exit_2(args, message, tmp_path):
    (tmp_path / "homes.toml").write_text("[fleet]\ncount = 2\nhomes = [37.4106, -6.0023, 0.0, 37.4107, -6.0023, 5.0]\n")
    (tmp_path / "far.toml").write_text("[fleet]\ncount = 2\nhomes = [37.0, -6.0, 0.0, 42.0, -6.0, 0.0]\n")
    args = [str(tmp_path / a) if a in ("homes.toml", "far.toml") else a for a in args]
    out = subprocess.run([*SITL, *args, "--duration", "1"], capture_output=True, text=True, timeout=60,
                         stdin=subprocess.DEVNULL)
    assert out.returncode == 2, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("sitl:")]
    assert len(lines) == 1 and message in lines[0], out.stderr
    assert "Traceback" not in out.stderr


def test_listed_homes_are_flown_and_said(tmp_path):
    (tmp_path / "homes.toml").write_text("[fleet]\nhomes = [37.0, -6.0, 2.0]\n")
    out = subprocess.run([*SITL, "--config", str(tmp_path / "homes.toml"), "--transport", "none", "--duration", "1"],
                         capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert out.returncode == 0 and "home 37.0000000 -6.0000000 2.0 m" in out.stderr, out.stderr  # a fleet of one
    (tmp_path / "homes.toml").write_text("[fleet]\ncount = 2\nhomes = [37.0, -6.0, 2.0, 37.001, -6.0, 0.0]\n")
    out = subprocess.run([*SITL, "--config", str(tmp_path / "homes.toml"), "--transport", "none", "--duration", "1"],
                         capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert out.returncode == 0 and "homes listed in [fleet] homes (first 37.0000000 -6.0000000 2.0 m)" in out.stderr, \
        out.stderr


def test_a_scenario_plays_on_every_vehicle_and_their_health_is_logged_per_robot(tmp_path):
    from sitl.runtime.recording import read_recording

    (tmp_path / "s.toml").write_text('[[event]]\ntime_s = 1.0\ndo = "take_off"\n'
                                     '[[event]]\ntime_s = 12.0\ndo = "fail gps off"\n')
    out = subprocess.run([*SITL, "--count", "2", "--id", "4", "--transport", "none", "--speedup", "0",
                          "--duration", "20", "--scenario", str(tmp_path / "s.toml"),
                          "--record", str(tmp_path / "fleet.rrd")],
                         capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    for rid in (4, 5):
        assert f"robot {rid}: s.toml at 12.00 s: fail gps off" in out.stderr
        assert f"robot {rid}: 12.00 s: fault gps detected" in out.stderr
        assert f"robot {rid}: 12.00 s: failsafe engaged: hover (GPS lost)" in out.stderr
    rec = read_recording(tmp_path / "fleet.rrd")
    for rid in (4, 5):
        t, z = rec.series("z", root=f"/vehicles/{rid}")
        assert z.max() > 2.0  # each took off (m)


def test_the_bridge_tool_drives_two_vehicles_over_their_two_ptys(tmp_path):
    from sitl.runtime.recording import read_recording

    proc = Process([*SITL, "--count", "2", "--id", "4", "--transport", "dsp", "--port", "pty",
                    "--speedup", "50", "--record", str(tmp_path / "fleet.rrd")], stdin=subprocess.DEVNULL)
    try:
        lines = proc.wait_lines("out", r"^robot \d+ DSP pseudo-terminal: /dev/pts/\d+$", 2)
        paths = {int(line.split()[1]): line.rsplit(" ", 1)[1] for line in lines}
        assert sorted(paths) == [4, 5] and paths[4] != paths[5]
        told = [line for line in proc.lines["out"] if "pseudo-terminal" in line]
        assert told == lines  # each vehicle's pty said once, with its robot (no unnamed repeat)
        # each vehicle is sent to its own waypoint: 6 m North of its home for robot 4, 4 m up for robot 5
        targets = {4: (0.0, 6.0, 3.0), 5: (0.0, 0.0, 4.0)}
        tools = {rid: Process([sys.executable, "-m", "tools.cli", "bridge", "--port", paths[rid], "--state-every",
                               "1", "--json", "--timeout", "30", "-c",
                               f"ping {rid}; mask 0x41; state on; takeoff; wait flying; xyz {e} {n} {u} 0; "
                               f"wait reached; quit"], stdin=subprocess.DEVNULL)
                 for rid, (e, n, u) in targets.items()}
        for rid, tool in tools.items():
            assert tool.finish(90) == 0, tool.lines
            frames = [json.loads(line) for line in tool.lines["out"] if line]
            acks = [f for f in frames if f["kind"] == "ack"]
            assert acks[0]["command"] == "PING" and acks[0]["token"] == rid
            last = [f for f in frames if f["kind"] == "state"][-1]["position"]  # when reached
            e, n, u = targets[rid]
            home = Home(37.4106, -6.0023, 0.0) if rid == 4 else fleet_homes(FleetSettings(count=2), Home(
                37.4106, -6.0023, 0.0))[1]
            x, y, _ = home.to_model(last["lat_e7"] / 1e7, last["lon_e7"] / 1e7, 0.0)
            assert math.hypot(x - n * 1e3, y + e * 1e3) < 1000 and abs(last["alt_mm"] - u * 1e3) < 500, last
        proc.p.send_signal(signal.SIGTERM)
        assert proc.finish() == 0
        # each vehicle's DSP traffic is filed under it in the one recording
        rec = read_recording(tmp_path / "fleet.rrd")
        for rid in (4, 5):
            texts = [str(t) for t in rec.temporal[f"/vehicles/{rid}/events/dsp"]["TextLog:text"].values]
            assert any(f"from Bridge: Ping(token={rid})" in t for t in texts), texts[:5]
            assert not any(f"Ping(token={9 - rid})" in t for t in texts)  # not the other vehicle's
    finally:
        proc.kill()


def test_each_vehicle_s_link_log_names_its_robot():
    """A fleet's transport lines (its threads' too) say which robot's link they are about."""
    proc = Process([*SITL, "--count", "2", "--id", "4", "--transport", "dsp", "--port", "pty", "--speedup", "1"],
                   stdin=subprocess.DEVNULL)
    try:
        lines = proc.wait_lines("out", r"^robot \d+ DSP pseudo-terminal: /dev/pts/\d+$", 2)
        paths = {int(line.split()[1]): line.rsplit(" ", 1)[1] for line in lines}
        opened = proc.wait_lines("err", r"DSP pseudo-terminal", 2)
        assert sorted(re.search(r"INFO: robot (\d+): DSP pseudo-terminal: (\S+)", line).groups()
                      for line in opened) == [("4", paths[4]), ("5", paths[5])], opened
        fd = os.open(paths[5], os.O_RDWR | os.O_NOCTTY)
        try:
            os.write(fd, b"$\x10")  # a frame begun and never finished: the reader thread refuses it
            refused = proc.wait_lines("err", r"sitl\.dsp WARNING: .*frame refused with error 3", 1)
            assert "WARNING: robot 5: frame refused" in refused[0], refused
        finally:
            os.close(fd)
        proc.p.send_signal(signal.SIGTERM)
        assert proc.finish() == 0
        closed = [re.search(r"INFO: robot (\d+): DSP link closed", line) for line in proc.lines["err"]
                  if line and "DSP link closed" in line]
        assert sorted(m.group(1) for m in closed if m) == ["4", "5"], proc.lines["err"]
    finally:
        proc.kill()


def test_every_started_participant_is_closed_once_and_a_failing_close_is_named():
    class Closing(Participant):
        def __init__(self, name, fail=False):
            self.name, self.fail, self.closed = name, fail, 0

        def close(self, sim):
            self.closed += 1
            if self.fail:
                raise RuntimeError("boom")

    members = build_fleet(Config().override("fleet", count=2), base_home=BASE)
    ps = [[Closing("a", fail=True)], [Closing("b")]]
    report = Fleet(members, None, ps, duration_s=0.5).run()
    assert report.steps == 10 and [p[0].closed for p in ps] == [1, 1]
    assert report.close_failures == ("a of robot 1",)


def test_the_console_s_error_goes_to_every_vehicle():
    import io

    from sitl.runtime.clock import make_clock
    from sitl.runtime.console import Console

    class StopOnError(Script):
        def after_step(self, sim, events):
            super().after_step(sim, events)
            if any(isinstance(e, ErrorInjected) for e in events):
                sim.stop("error seen")

    members = build_fleet(Config().override("fleet", count=3), base_home=BASE)
    scripts = [StopOnError() for _ in members]
    # paced, so the loop is still running when the console's line arrives (bounded: 60 s simulated)
    fleet = Fleet(members, make_clock(0.05, 20.0), [[s] for s in scripts], duration_s=60.0)
    Console(fleet, stream=io.StringIO("e 42 7\n"), err=io.StringIO()).start()
    fleet.run()
    assert fleet.stop_reason == "error seen"
    for s in scripts:
        assert [(e.code, e.detail) for e in s.events if isinstance(e, ErrorInjected)] == [(42, 7)]
