"""The MAVLink transport on real sockets (127.0.0.1) with pymavlink ground stations: handshake,
telemetry rates, missions, error paths, robustness, packet loss, the CLI at --speedup 20, TCP and
serial endpoints, and a 1,000-item mission flown to the end."""

from __future__ import annotations

import math
import os
import random
import socket
import struct
import subprocess
import sys
import time

import pytest

from mavlink_support import (HOME, NAN, Gcs, SimThread, geo, item, model_xy, running, speed,
                             wait_until, waypoint)

from protocol.mavlink.codec import Decoder, Encoder
from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.flavour import FLAVOURS
from protocol.mavlink.streams import DEFAULT_RATES_HZ
from sitl.core.vehicle import FlightPhase

from pymavlink import mavutil

A, D, U = mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_UNSUPPORTED


def _mission(home=HOME):
    """A mission with every supported item."""
    lat, lon = geo(home, 12, 4)
    return [
        item(0, mav.MAV_CMD_NAV_TAKEOFF, z=4.0),
        speed(1, 1.8),
        waypoint(2, home, 8, 0, 4, hold=0.5, radius=1.0, yaw=90.0),
        waypoint(3, home, 8, 8, 5),
        item(4, mav.MAV_CMD_NAV_LOITER_TIME, *geo(home, 0, 8), 5.0, p1=1.0, p4=NAN),
        item(5, mav.MAV_CMD_DO_JUMP, frame=mav.MAV_FRAME_MISSION, p1=3, p2=1),
        item(6, mav.MAV_CMD_NAV_LAND, lat, lon, 0.0, p4=NAN),
    ]


def _f32(value: float) -> str:
    return repr(struct.unpack("<f", struct.pack("<f", value))[0])


def _fields(m):
    """An item's fields as they travel (float32 on the wire; NaN equal to NaN)."""
    return (m.seq, m.frame, m.command, m.autocontinue, _f32(m.param1), _f32(m.param2), _f32(m.param3),
            _f32(m.param4), m.x, m.y, _f32(m.z), m.mission_type)


# -- handshake ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("flavour", ["px4", "ardupilot", "generic"])
def test_handshake(flavour):
    with running(flavour=flavour, robot_id=7) as sim:
        gcs = Gcs(sim.port())
        hb = gcs.connect()
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (7, 1)
        assert hb.type == mav.MAV_TYPE_HELICOPTER and hb.autopilot == FLAVOURS[flavour].autopilot
        assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.system_status == mav.MAV_STATE_STANDBY and hb.mavlink_version == 3
        if flavour != "generic":  # pymavlink reads PX4 and ArduCopter modes; generic has none of its own
            assert mavutil.mode_string_v10(hb) == "LOITER"
        ack = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == A and (ack.target_system, ack.target_component) == (255, 190)
        version = gcs.recv("AUTOPILOT_VERSION")
        encoding = "C_CAST" if flavour == "ardupilot" else "BYTEWISE"
        for cap in ("MISSION_INT", "COMMAND_INT", "MAVLINK2", "MISSION_FLOAT", f"PARAM_ENCODE_{encoding}"):
            assert version.capabilities & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{cap}"), cap
        gcs.close()


# -- telemetry -------------------------------------------------------------------------------------------------
def test_every_telemetry_message_over_udp_and_adjustable():
    """A smoke test on real sockets; the rates themselves are tested on an injected clock (test_mavlink_codec)."""
    with running(speedup=10) as sim:
        gcs = Gcs(sim.port())
        gcs.connect()
        expected = {mav.mavlink_map[i].msgname for i in DEFAULT_RATES_HZ} | {"HEARTBEAT"}
        seen = set()
        wait_until(lambda: seen.update(m.get_type() for m in gcs.collect(0.2)) or expected <= seen, 10,
                   what=f"every default message ({sorted(expected)})")
        pos = gcs.recv("GLOBAL_POSITION_INT")
        assert (pos.lat, pos.lon) == geo(HOME, 0, 0)
        att = mav.MAVLINK_MSG_ID_ATTITUDE
        assert gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1).result == A
        gcs.flush(0.2)
        assert gcs.recv("ATTITUDE", timeout=0.5) is None
        assert gcs.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0).result == A
        assert gcs.recv("ATTITUDE", timeout=2.0) is not None
        gcs.mav.timesync_send(0, 4242)
        assert gcs.recv("TIMESYNC", cond=lambda m: m.ts1 == 4242).tc1 > 0
        gcs.mav.ping_send(1234, 9, 0, 0)
        assert gcs.recv("PING", cond=lambda m: m.seq == 9).target_system == 255
        gcs.close()


def test_two_ground_stations_each_get_telemetry_and_their_own_answers():
    with running() as sim:
        a, b = Gcs(sim.port(), system_id=255), Gcs(sim.port(), system_id=254)
        a.connect()
        b.connect()
        assert a.command(mav.MAV_CMD_GET_HOME_POSITION).result == A
        assert a.recv("HOME_POSITION").altitude == int(HOME.alt_m * 1000)
        assert b.recv("COMMAND_ACK", timeout=0.5) is None  # the ACK went to the sender only
        assert b.recv("GLOBAL_POSITION_INT") is not None
        assert sim.link(lambda link: len(link.peers)) == 2
        a.close()
        b.close()


# -- missions -------------------------------------------------------------------------------------------------------
def test_mission_round_trip_clear_and_set_current():
    with running() as sim:
        gcs = Gcs(sim.port())
        gcs.connect()
        items = _mission()
        ack = gcs.upload(items)
        assert ack.type == mav.MAV_MISSION_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
        down = gcs.download()
        assert [_fields(m) for m in down] == [_fields(m) for m in items]
        assert [m.current for m in down] == [1, 0, 0, 0, 0, 0, 0]
        assert gcs.recv("MISSION_CURRENT", cond=lambda m: m.total == 7) is not None
        gcs.mav.mission_set_current_send(1, 1, 3)
        assert gcs.recv("MISSION_CURRENT", cond=lambda m: m.seq == 3) is not None
        assert gcs.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 2).result == A
        assert gcs.recv("MISSION_CURRENT", cond=lambda m: m.seq == 2) is not None
        # legacy MISSION_ITEM upload: stored (and downloaded) as MISSION_ITEM_INT
        assert gcs.upload(items[:4], legacy=True).type == mav.MAV_MISSION_ACCEPTED
        down = gcs.download()
        assert [(m.command, m.frame) for m in down] == [(m.command, m.frame) for m in items[:4]]
        assert all(abs(m.x - i.x) <= 50 and abs(m.y - i.y) <= 50 for m, i in zip(down, items[:4]))
        gcs.mav.mission_clear_all_send(1, 1, 0)
        assert gcs.recv("MISSION_ACK").type == mav.MAV_MISSION_ACCEPTED
        assert gcs.download() == []
        for mission_type in (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
            assert gcs.download(mission_type=mission_type) == []
            gcs.mav.mission_count_send(1, 1, 1, mission_type)
            assert gcs.recv("MISSION_ACK").type == mav.MAV_MISSION_UNSUPPORTED
        gcs.close()


def test_mission_flown_with_reached_for_every_item():
    with running(speedup=20) as sim:
        gcs = Gcs(sim.port())
        gcs.connect()
        items = _mission()
        assert gcs.upload(items).type == mav.MAV_MISSION_ACCEPTED
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A
        assert gcs.command(mav.MAV_CMD_MISSION_START, 0, 0).result == A
        reached = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m = gcs.recv(["MISSION_ITEM_REACHED", "MISSION_CURRENT"], timeout=1.0)
            if m is None:
                continue
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif m.mission_state == mav.MISSION_STATE_COMPLETE:
                break
        # the jump repeats 3..5 once; the last item (the landing) is reached too
        assert reached == [0, 1, 2, 3, 4, 5, 3, 4, 5, 6]
        assert wait_until(lambda: sim.probe(lambda v: v.phase is FlightPhase.LANDED and not v.armed), 10)
        x, y, _ = sim.probe(lambda v: v.airframe.outputs()[:3])
        lx, ly = model_xy(HOME, *geo(HOME, 12, 4))
        assert math.hypot(x - lx, y - ly) < 1000
        gcs.close()


def test_every_error_path():
    with running(flavour="px4") as sim:
        gcs = Gcs(sim.port())
        gcs.connect()
        good = _mission()
        assert gcs.upload(good).type == mav.MAV_MISSION_ACCEPTED
        # an item the vehicle cannot fly: the matching error, a STATUSTEXT naming it, the old mission kept
        bad = good[:3] + [item(3, mav.MAV_CMD_DO_SET_SERVO, frame=2, p1=1, p2=1500)]
        assert gcs.upload(bad).type == mav.MAV_MISSION_UNSUPPORTED
        text = gcs.recv("STATUSTEXT", cond=lambda m: "Mission item 3" in m.text)
        assert "DO_SET_SERVO" in text.text
        frame = good[:2] + [item(2, 16, 0, 0, 5, frame=mav.MAV_FRAME_LOCAL_NED)]
        assert gcs.upload(frame).type == mav.MAV_MISSION_UNSUPPORTED_FRAME
        assert len(gcs.download()) == len(good)
        # an abandoned upload times out on the vehicle (wall time) and leaves the old mission
        gcs.mav.mission_count_send(1, 1, 5, 0)
        gcs.recv("MISSION_REQUEST_INT")
        gcs.mav.send(waypoint(0, HOME, 50, 50, 9))
        ack = gcs.recv("MISSION_ACK", timeout=6.0)
        assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED
        gcs.flush()
        assert [_fields(m) for m in gcs.download()] == [_fields(m) for m in good]
        # a second ground station may not upload while one does
        other = Gcs(sim.port(), system_id=250)
        other.connect()
        gcs.mav.mission_count_send(1, 1, 3, 0)
        gcs.recv("MISSION_REQUEST_INT")
        other.mav.mission_count_send(1, 1, 2, 0)
        assert other.recv("MISSION_ACK").type == mav.MAV_MISSION_DENIED
        gcs.mav.mission_ack_send(1, 1, mav.MAV_MISSION_OPERATION_CANCELLED, 0)
        # commands: unknown, NaN, out of range, impossible now
        assert gcs.command(31000).result == U
        assert gcs.command(mav.MAV_CMD_DO_SET_SERVO, 1, 1500).result == U
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, NAN).result == D
        assert gcs.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, NAN).result == D
        assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, -100).result == D
        assert gcs.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == D
        assert gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 1, 0).result == D  # MANUAL
        assert gcs.command(mav.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 37.41, -6.0, 20).result == \
            mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert gcs.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 99).result == mav.MAV_RESULT_FAILED
        # arm, take off; a retried take-off is answered, not executed again; disarm in the air refused
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A
        assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN).result == A
        assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN, confirmation=1).result == A
        assert sim.link(lambda link: link.dedup.retries) == 1
        wait_until(lambda: sim.probe(lambda v: v.phase is FlightPhase.FLYING), 20, what="flying")
        assert sum(1 for e in sim.observer.events if type(e).__name__ == "PhaseChanged"
                   and e.new == "taking_off") == 1
        assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 30.0).result == D
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == D
        # parameters: unknown names unanswered, bad values answered with the value in force
        gcs.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
        assert gcs.recv("PARAM_VALUE", timeout=0.5) is None
        gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", -4.0, mav.MAV_PARAM_TYPE_REAL32)
        assert gcs.recv("PARAM_VALUE").param_value == pytest.approx(1.0)
        gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", 1.7, mav.MAV_PARAM_TYPE_REAL32)
        assert gcs.recv("PARAM_VALUE").param_value == pytest.approx(1.7)
        assert sim.probe(lambda v: v.waypoint_speed_mm_s) == 1700
        # MAVLink FTP: a NAK, so clients fall back to the parameter protocol
        payload = [0] * 251
        payload[3] = 4  # OpenFileRO
        gcs.mav.file_transfer_protocol_send(0, 1, 1, payload)
        nak = gcs.recv("FILE_TRANSFER_PROTOCOL")
        assert nak.payload[3] == 129
        assert sim.vehicle.phase is FlightPhase.FLYING
        gcs.close()
        other.close()


def test_commands_and_answers_go_into_the_recording():
    class Recorder:
        def __init__(self):
            self.events = []

        def log_event(self, text, level="INFO", source="transport", time_s=None):
            self.events.append((source, level, text))

    sim = SimThread()
    sim.sim.recorder = Recorder()  # what the recording participant sets when it starts
    with sim:
        gcs = Gcs(sim.port())
        gcs.connect()
        assert gcs.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == D
        wait_until(lambda: any("COMMAND_ACK" in t for _, _, t in sim.sim.recorder.events), 5, what="the ACK")
        events = sim.sim.recorder.events
        assert any(s == "mavlink" and "COMMAND_LONG" in t and t.startswith("from 127.0.0.1:") for s, _, t in events)
        assert any(level == "WARN" and "COMMAND_ACK" in t for _, level, t in events)
        assert not any("ATTITUDE" in t for _, _, t in events)
        gcs.close()


# -- robustness -------------------------------------------------------------------------------------------------------------
def test_garbage_truncated_frames_bad_crcs_and_a_flood_never_disturb():
    with running() as sim:
        gcs = Gcs(sim.port())
        gcs.connect()
        attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        attacker.bind(("127.0.0.1", 0))
        attacker.settimeout(0.05)
        target = ("127.0.0.1", sim.port())
        frame = Encoder(9).encode(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        rng = random.Random(5)
        for i in range(10_000):
            kind = i % 4
            if kind == 0:
                blob = rng.randbytes(rng.randrange(1, 280))
            elif kind == 1:
                blob = frame[:rng.randrange(1, len(frame))]  # truncated
            elif kind == 2:
                corrupt = bytearray(frame)
                corrupt[rng.randrange(1, len(frame))] ^= 1 + rng.randrange(255)  # bad CRC or header
                blob = bytes(corrupt)
            else:
                blob = b"\xfd" + rng.randbytes(rng.randrange(0, 60))
            attacker.sendto(blob, target)
            if i % 2000 == 0:  # the valid ground station is answered all along
                assert gcs.command(mav.MAV_CMD_GET_HOME_POSITION).result == A
        wait_until(lambda: sim.transport.stats.datagrams_in >= 10_000, 20, what="the flood to be read")
        stats = sim.transport.endpoints[0].decoder.stats
        assert stats.bad + stats.unknown > 5000 and stats.datagrams >= 10_000
        assert gcs.command(mav.MAV_CMD_GET_HOME_POSITION).result == A
        assert gcs.recv("HEARTBEAT", timeout=2) is not None
        with pytest.raises(socket.timeout):
            attacker.recvfrom(4096)  # never a byte to a peer that spoke no valid MAVLink
        assert sim.link(lambda link: len(link.peers)) == 1
        assert sim.probe(lambda v: (v.armed, v.phase, v.queued)) == (False, FlightPhase.LANDED, 0)
        gcs.close()
        attacker.close()


def test_an_unknown_sender_of_valid_mavlink_becomes_a_ground_station():
    with running() as sim:
        newcomer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        newcomer.bind(("127.0.0.1", 0))
        newcomer.settimeout(3)
        newcomer.sendto(Encoder(200).encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)),
                        ("127.0.0.1", sim.port()))
        data, _ = newcomer.recvfrom(65535)
        assert Decoder().datagram(data)
        newcomer.close()


# -- the CLI at --speedup 20 ---------------------------------------------------------------------------------------------
def _sitl(*args, **kw):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", MAVLINK20="1")
    return subprocess.Popen([sys.executable, "-m", "sitl", *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kw)


@pytest.mark.timing
def test_cli_at_speedup_20_keeps_protocol_timeouts_on_wall_time():
    """The CLI's smoke test at 20x; the heartbeat count and the re-requests are wall-clock bounds, kept wide."""
    gcs = Gcs.listening()
    proc = _sitl("--transport", "mavlink", f"udp:127.0.0.1:{gcs.port}", "--speedup", "20", "--id", "3",
                 "--flavour", "px4")
    try:
        hb = gcs.recv("HEARTBEAT", timeout=20)
        assert hb is not None and hb.get_srcSystem() == 3
        gcs.target_system = 3
        gcs.heartbeat()
        # HEARTBEAT stays at 1 Hz of wall time at 20x
        beats = [m for m in gcs.collect(3.0) if m.get_type() == "HEARTBEAT"]
        assert len(beats) == pytest.approx(3, abs=1)
        # a slow ground station: 150 ms per item is well inside the 250 ms wall-time timeout,
        # though it is 3 s of simulated time per item
        items = [waypoint(i, HOME, 4 * i, 0, 5) for i in range(8)]
        gcs.mav.mission_count_send(3, 1, len(items), 0)
        rerequests = 0
        seen = set()
        ack = None
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            m = gcs.recv(["MISSION_REQUEST_INT", "MISSION_ACK"], timeout=1.0)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                ack = m
                break
            rerequests += m.seq in seen
            seen.add(m.seq)
            time.sleep(0.15)  # the slow ground station this test is about
            items[m.seq].target_system = 3
            gcs.mav.send(items[m.seq])
        # a timeout on simulated time (12.5 ms of wall time here) would have asked again for every item
        assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED and rerequests <= 1
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A
        assert gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION).result == A
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
        gcs.close()
    assert proc.returncode == 0, err
    assert "transport mavlink" in err and "udpout:127.0.0.1" in err


@pytest.mark.parametrize("args, message", [
    (["--transport", "mavlink", "bogus:1"], "unknown kind 'bogus'"),
    (["--transport", "mavlink", "udp:127.0.0.1:99999"], "outside 1..65535"),
    (["--transport", "mavlink", "--flavour", "px4", "udp:1:2:3"], "expected HOST:PORT"),
    (["--transport", "mavlink", "--wipe"], "give --state FILE too"),
    (["--transport", "dsp", "--state", "s.json"], "only the MAVLink transport keeps state"),
    (["--transport", "mavlink", "--gcs", "1.2.3.4:99999"], "is not 1..65535"),
    (["--transport", "mavlink", "--signing-trusted", "udpin:127.0.0.1:7"], "is not one of the endpoints"),
    (["--transport", "mavlink", "--gcs-sysid", "300"], "system ids 1..255"),
    (["--transport", "mavlink", "--signing-key", "/nonexistent/key"], "signing key file /nonexistent/key"),
])
def test_cli_bad_endpoints_exit_2(args, message):
    proc = _sitl(*args, "--duration", "1")
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 2 and message in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cli_endpoint_in_use_exits_2():
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        proc = _sitl("--transport", "mavlink", f"udpin:127.0.0.1:{busy.getsockname()[1]}", "--duration", "1")
        out, err = proc.communicate(timeout=30)
    finally:
        busy.close()
    assert proc.returncode == 2 and "in use" in err and "Traceback" not in err


# -- TCP and serial endpoints ---------------------------------------------------------------------------------------------------
def test_tcp_server_and_client_endpoints():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(10)
    with running(endpoints=("tcpin:127.0.0.1:0", f"tcp:127.0.0.1:{server.getsockname()[1]}")) as sim:
        # tcpin: a connected ground station is told from its connection on
        client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sim.port(0)}", source_system=255,
                                            source_component=190, dialect="common")
        assert client.wait_heartbeat(timeout=10) is not None
        client.mav.command_long_send(1, 1, mav.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
        assert client.recv_match(type="COMMAND_ACK", blocking=True, timeout=5).result == A
        client.close()
        # tcp: the vehicle connects to a server
        conn, _ = server.accept()
        conn.settimeout(5)
        decoder = Decoder()
        got = []
        deadline = time.monotonic() + 10
        while not any(m.get_type() == "HEARTBEAT" for m in got) and time.monotonic() < deadline:
            got += decoder.stream(conn.recv(4096))
        assert any(m.get_type() == "HEARTBEAT" for m in got)
        conn.close()
    server.close()


def test_serial_endpoint_on_a_pseudo_terminal():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    try:
        with running(endpoints=(f"{path}:115200",)) as sim:
            os.set_blocking(master, False)
            decoder = Decoder()
            gcs = mav.MAVLink(None, srcSystem=255, srcComponent=190)

            def read_until(kind, timeout=10):
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    try:
                        for m in decoder.stream(os.read(master, 4096)):
                            if m.get_type() == kind:
                                return m
                    except BlockingIOError:
                        time.sleep(0.01)
                return None

            assert read_until("HEARTBEAT") is not None
            os.write(master, mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs))
            assert read_until("COMMAND_ACK").result == A
            assert sim.probe(lambda v: v.armed)
    finally:
        os.close(master)
        os.close(slave)


# -- a 1,000-item mission -----------------------------------------------------------------------------------------------------------
def test_thousand_item_mission_flies_to_the_end_at_high_speedup():
    n = 1000
    radius = n * 1.0 / (2 * math.pi)  # waypoints 1 m apart on a circle: the path turns gently everywhere
    items = [speed(0, 2.0)]
    for i in range(n):
        a = 2 * math.pi * i / n
        items.append(waypoint(len(items), HOME, radius * math.sin(a), radius * (1 - math.cos(a)), 5))
    with running(speedup=200) as sim:
        gcs = Gcs(sim.port())
        gcs.connect()
        assert gcs.upload(items, timeout=60).type == mav.MAV_MISSION_ACCEPTED
        assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A
        assert gcs.command(mav.MAV_CMD_DO_SET_MODE, *mavutil.px4_map["MISSION"]).result == A
        reached = []
        deadline = time.monotonic() + 60
        done = False
        while not done and time.monotonic() < deadline:
            m = gcs.recv(["MISSION_ITEM_REACHED", "MISSION_CURRENT"], timeout=1.0)
            if m is None:
                continue
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif m.mission_state == mav.MISSION_STATE_COMPLETE:
                done = True
        assert done, f"{len(reached)} items reached"
        reached += [m.seq for m in gcs.collect(0.3) if m.get_type() == "MISSION_ITEM_REACHED"]
        assert sorted(set(reached)) == list(range(n + 1))
        accepted = [e for e in sim.observer.events if type(e).__name__ == "WaypointAccepted"]
        assert len(accepted) == n  # every waypoint went through the 16-slot buffer
        assert sim.probe(lambda v: v.capacity) == 16
        x, y, _ = sim.probe(lambda v: v.airframe.outputs()[:3])
        last = model_xy(HOME, items[-1].x, items[-1].y)
        assert math.hypot(x - last[0], y - last[1]) < 1000
        gcs.close()
