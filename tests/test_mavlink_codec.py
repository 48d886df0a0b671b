"""The MAVLink transport without sockets: endpoints, flavours, codec, streams, parameters, the mission
and command microservices and the mission executor, fed bytes and messages, in lockstep."""

from __future__ import annotations

import math
import random
import struct

import pytest

from mavlink_support import HOME, NAN, Harness, geo, item, model_xy, speed, waypoint

from protocol.mavlink import endpoints as ep
from protocol.mavlink.codec import Decoder, Encoder
from protocol.mavlink.commands import Command, CommandDeduplicator
from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.flavour import ARDUPILOT, FLAVOURS, GENERIC, PX4, Mode
from protocol.mavlink.mission import MissionItem, MissionService
from protocol.mavlink.params import make_param_table
from protocol.mavlink.streams import DEFAULT_RATES_HZ, StreamScheduler
from sitl.runtime.config import Config
from sitl.runtime.participant import UserError
from sitl.core.events import WaypointAccepted
from sitl.runtime.simulation import build_vehicle
from sitl.core.vehicle import FlightPhase

from pymavlink import mavutil

A, D, TR, U, F = (mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_DENIED, mav.MAV_RESULT_TEMPORARILY_REJECTED,
                  mav.MAV_RESULT_UNSUPPORTED, mav.MAV_RESULT_FAILED)


def pack(msg, system=255, component=190, seq=0) -> bytes:
    m = mav.MAVLink(None, srcSystem=system, srcComponent=component)
    m.seq = seq
    return bytes(msg.pack(m))


# -- endpoints -----------------------------------------------------------------------------------
@pytest.mark.parametrize("text, kind, host, port", [
    ("udp:127.0.0.1:14550", "udpout", "127.0.0.1", 14550),
    ("udpout:localhost:14551", "udpout", "localhost", 14551),
    ("udp:14550", "udpout", "127.0.0.1", 14550),
    ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
    ("udpin:14540", "udpin", "127.0.0.1", 14540),
    ("udpin:127.0.0.1:0", "udpin", "127.0.0.1", 0),
    ("tcpin:127.0.0.1:5760", "tcpin", "127.0.0.1", 5760),
    ("tcp:127.0.0.1:5760", "tcpout", "127.0.0.1", 5760),
])
def test_endpoint_forms(text, kind, host, port):
    e = ep.parse_endpoint(text)
    assert (e.kind, e.host, e.port) == (kind, host, port)


def test_serial_endpoints_and_default():
    assert ep.parse_endpoint("/dev/ttyUSB0:57600") == ep.Endpoint("serial", device="/dev/ttyUSB0", baud=57600)
    assert ep.parse_endpoint("/dev/ttyACM0").baud == ep.DEFAULT_SERIAL_BAUD
    assert ep.parse_endpoint("serial:/dev/pts/3:115200").device == "/dev/pts/3"
    assert [str(e) for e in ep.parse_endpoints([])] == ["udpout:127.0.0.1:14550"]


@pytest.mark.parametrize("text", ["", "udp", "udp:", "foo:1:2", "udp:1.2.3.4:99999", "udp:1.2.3.4:0",
                                  "udp:h:o:st:1", "udpin:bad host:1", "/dev/ttyS0:9", "udp:x:port",
                                  "tcp:127.0.0.1:-1"])
def test_bad_endpoints_are_user_errors(text):
    with pytest.raises(UserError) as info:
        ep.parse_endpoint(text)
    assert "udp:HOST:PORT" in str(info.value)


def test_duplicate_endpoints_refused():
    with pytest.raises(UserError):
        ep.parse_endpoints(["udp:14550", "udp:127.0.0.1:14550"])


# -- flavours ------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", list(Mode))
def test_px4_modes_as_pymavlink_and_mavsdk_read_them(mode):
    base, custom = PX4.encode_mode(mode, armed=True)
    assert base & mav.MAV_MODE_FLAG_SAFETY_ARMED and base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    expected = {"hold": "LOITER", "guided": "LOITER", "mission": "MISSION", "takeoff": "TAKEOFF",
                "land": "LAND", "rtl": "RTL"}[mode.value]
    assert mavutil.interpret_px4_mode(base, custom) == expected
    # MAVSDK and pymavlink send DO_SET_MODE(base, main, sub) from px4_map
    pb, main, sub = mavutil.px4_map[expected]
    assert PX4.decode_mode(pb, main, sub) is (Mode.HOLD if mode is Mode.GUIDED else mode)
    assert PX4.decode_custom_mode(pb, custom) is (Mode.HOLD if mode is Mode.GUIDED else mode)


@pytest.mark.parametrize("mode", list(Mode))
def test_ardupilot_modes_as_copter_numbers(mode):
    base, custom = ARDUPILOT.encode_mode(mode, armed=False)
    assert not base & mav.MAV_MODE_FLAG_SAFETY_ARMED
    name = mavutil.mode_mapping_bynumber(mav.MAV_TYPE_HELICOPTER)[custom]
    assert name == ARDUPILOT.mode_name(mode)
    assert name == {"hold": "LOITER", "mission": "AUTO", "takeoff": "GUIDED", "guided": "GUIDED",
                    "land": "LAND", "rtl": "RTL"}[mode.value]
    back = ARDUPILOT.decode_mode(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom)
    assert back is (Mode.GUIDED if mode is Mode.TAKEOFF else mode)


def test_unsupported_modes_decode_to_none():
    assert PX4.decode_mode(1, 3, 0) is None  # POSCTL
    assert PX4.decode_mode(1, 1, 0) is None  # MANUAL
    assert PX4.decode_mode(NAN, 4, 4) is None
    assert ARDUPILOT.decode_mode(1, 0) is None  # STABILIZE
    assert ARDUPILOT.decode_mode(0, 3) is None  # no custom flag
    assert GENERIC.decode_mode(mav.MAV_MODE_AUTO_ARMED, 0) is Mode.MISSION
    assert GENERIC.decode_mode(mav.MAV_MODE_GUIDED_ARMED, 0) is Mode.HOLD
    assert GENERIC.decode_standard_mode(mav.MAV_STANDARD_MODE_MISSION) is Mode.MISSION
    assert GENERIC.decode_standard_mode(NAN) is None


def test_takeoff_altitude_conventions():
    assert PX4.takeoff_height_m(15.0, None, 12.0) == pytest.approx(3.0)  # AMSL
    assert ARDUPILOT.takeoff_height_m(3.0, None, 12.0) == 3.0  # above home
    assert GENERIC.takeoff_height_m(3.0, None, 12.0) == 3.0
    assert PX4.takeoff_height_m(3.0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 12.0) == 3.0
    assert ARDUPILOT.takeoff_height_m(15.0, mav.MAV_FRAME_GLOBAL_INT, 12.0) == pytest.approx(3.0)
    assert PX4.takeoff_height_m(NAN, None, 12.0) is None


# -- codec ---------------------------------------------------------------------------------------------
def test_datagram_decoding_counts_and_isolates_garbage():
    hb = pack(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    d = Decoder()
    assert [m.get_type() for m in d.datagram(hb + hb)] == ["HEARTBEAT", "HEARTBEAT"]
    assert d.datagram(b"\x00garbage\xff" + hb)[0].get_type() == "HEARTBEAT"
    # a truncated frame at the end of one datagram never glues onto the next
    assert d.datagram(hb[:7]) == []
    assert [m.get_type() for m in d.datagram(hb[7:] + hb)] == ["HEARTBEAT"]
    bad = bytearray(hb)
    bad[-1] ^= 0xFF
    assert d.datagram(bytes(bad)) == []
    assert d.stats.bad >= 2 and d.stats.messages == 4


def test_unknown_message_ids_are_not_valid_mavlink():
    frame = bytearray(pack(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
    frame[7:10] = (0x42, 0x42, 0x00)  # an id no dialect here knows
    d = Decoder()
    assert d.datagram(bytes(frame)) == [] and d.stats.unknown == 1


def test_stream_decoding_keeps_partial_frames():
    hb = pack(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    d = Decoder()
    assert d.stream(hb[:5]) == []
    assert len(d.stream(hb[5:] + hb[:3])) == 1
    assert len(d.stream(hb[3:])) == 1


def test_fuzzed_bytes_never_raise():
    rng = random.Random(7)
    hb = pack(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    d = Decoder()
    for i in range(3000):
        blob = bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 300)))
        if i % 3 == 0:
            blob = bytes([0xFD]) + blob  # looks like the start of a frame
        if i % 5 == 0:
            cut = rng.randrange(len(hb))
            blob = blob + hb[:cut]
        d.datagram(blob)
        d.stream(blob)
    assert len(d.datagram(hb)) == 1


def test_encoder_sequence_numbers_per_peer():
    e1, e2 = Encoder(7), Encoder(7)
    msg = mav.MAVLink_heartbeat_message(4, 12, 0, 0, 0, 3)
    frames = [e1.encode(msg) for _ in range(3)] + [e2.encode(msg)]
    decoded = [Decoder().datagram(f)[0] for f in frames]
    assert [m.get_seq() for m in decoded] == [0, 1, 2, 0]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in decoded} == {(7, 1)}


# -- streams ---------------------------------------------------------------------------------------------
def test_stream_defaults_and_changes():
    s = StreamScheduler(0.0)
    sent = {}
    t = 0.0
    while t < 10.0:
        for msg_id in s.due(t):
            sent[msg_id] = sent.get(msg_id, 0) + 1
        t += 0.01
    assert sent[mav.MAVLINK_MSG_ID_HEARTBEAT] == 10
    for msg_id, hz in DEFAULT_RATES_HZ.items():
        assert sent[msg_id] == pytest.approx(10 * hz, abs=1)
    assert s.set_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 500_000, 10.0)
    assert s.interval_us(mav.MAVLINK_MSG_ID_ATTITUDE) == 500_000
    assert s.set_interval(mav.MAVLINK_MSG_ID_ATTITUDE, -1, 10.0) and s.interval_us(mav.MAVLINK_MSG_ID_ATTITUDE) == -1
    assert s.set_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 0, 10.0)
    assert s.interval_us(mav.MAVLINK_MSG_ID_ATTITUDE) == 100_000
    assert not s.set_interval(mav.MAVLINK_MSG_ID_HIGHRES_IMU, 1000, 10.0)
    assert s.request_data_stream(mav.MAV_DATA_STREAM_POSITION, 2, True, 10.0)
    assert s.interval_us(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 500_000
    assert s.request_data_stream(mav.MAV_DATA_STREAM_ALL, 0, False, 10.0)
    assert s.due(11.0) == [mav.MAVLINK_MSG_ID_HEARTBEAT]
    assert s.request_data_stream(mav.MAV_DATA_STREAM_ALL, 0, True, 11.0)
    assert s.interval_us(mav.MAVLINK_MSG_ID_ATTITUDE) == 100_000


@pytest.mark.parametrize("speedup", [1.0, 10.0])
def test_every_telemetry_message_at_its_wall_time_rate_and_adjustable(speedup):
    h = Harness(speedup=speedup)
    h.run_wall(0.5)
    window = 4.0
    counts = {}
    for m in h.run_wall(window):
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    expected = {mav.mavlink_map[i].msgname: hz for i, hz in DEFAULT_RATES_HZ.items()}
    expected["HEARTBEAT"] = 1.0
    for name, hz in expected.items():  # rates on the link's (wall) clock, whatever the speed-up
        assert counts.get(name, 0) == pytest.approx(hz * window, abs=1), (name, counts)
    got = {m.get_type(): m for m in h.run_wall(2.0)}
    assert (got["GLOBAL_POSITION_INT"].lat, got["GLOBAL_POSITION_INT"].lon) == geo(HOME, 0, 0)
    assert got["GLOBAL_POSITION_INT"].alt == pytest.approx(HOME.alt_m * 1000, abs=5)
    assert got["EXTENDED_SYS_STATE"].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert got["SYS_STATUS"].onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK
    assert got["MISSION_CURRENT"].mission_state == mav.MISSION_STATE_NO_MISSION
    att = mav.MAVLINK_MSG_ID_ATTITUDE

    def attitudes(seconds):
        return sum(m.get_type() == "ATTITUDE" for m in h.run_wall(seconds))

    assert h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 500_000) == A
    assert attitudes(3.0) == pytest.approx(6, abs=1)
    assert h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1) == A
    assert attitudes(1.0) == 0
    assert h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0) == A
    assert attitudes(1.0) == pytest.approx(10, abs=1)
    h.send(mav.MAVLink_request_data_stream_message(1, 1, mav.MAV_DATA_STREAM_EXTRA1, 0, 0))
    assert attitudes(1.0) == 0
    assert h.command(mav.MAV_CMD_REQUEST_MESSAGE, att) == A
    assert len(h.take("ATTITUDE")) == 1


def test_a_late_scheduler_does_not_burst():
    s = StreamScheduler(0.0)
    s.due(0.5)
    late = s.due(5.0)
    assert late.count(mav.MAVLINK_MSG_ID_ATTITUDE) == 1
    assert mav.MAVLINK_MSG_ID_ATTITUDE not in s.due(5.01)


# -- parameters ---------------------------------------------------------------------------------------------
def test_param_names_and_encodings_per_flavour():
    v = build_vehicle(Config(), home=HOME)
    px4, apm = make_param_table(PX4), make_param_table(ARDUPILOT)
    assert px4.defs[0].name == "MIS_TAKEOFF_ALT" and apm.defs[0].name == "PILOT_TKOFF_ALT"
    assert px4.defs[1].name == "MPC_XY_CRUISE" and apm.defs[1].name == "WPNAV_SPEED"
    assert px4.defs[0].get(v) == pytest.approx(3.0) and apm.defs[0].get(v) == pytest.approx(300.0)
    cap = px4.index["HERO_BUF_CAP"]
    wire = px4.value_message(v, cap).param_value
    assert struct.unpack("<i", struct.pack("<f", wire))[0] == 16  # bytewise
    assert apm.value_message(v, apm.index["HERO_BUF_CAP"]).param_value == 16.0  # C cast
    i, reason = apm.set(v, b"WPNAV_SPEED", 250.0)
    assert reason is None and v.waypoint_speed_mm_s == 2500
    i, reason = px4.set(v, "HERO_BUF_CAP", struct.unpack("<f", struct.pack("<i", 4))[0])
    assert reason is None and v.capacity == 4
    i, reason = px4.set(v, "HERO_BUF_CAP", struct.unpack("<f", struct.pack("<i", 999))[0])
    assert reason and v.capacity == 4
    assert px4.set(v, "NOPE", 1.0) == (None, "unknown parameter 'NOPE'")
    assert px4.set(v, "HERO_TOL_XY", NAN)[1]
    assert px4.set(v, "HERO_TOL_XY", 0.8)[1] is None
    assert v.guidance.tolerance_xy_mm == pytest.approx(800.0)
    assert v.airframe.guidance.params.tolerance_xy_mm == pytest.approx(800.0)
    assert px4.set(v, "HERO_SERVO_LAG", 0.7)[1] is None and v.airframe.plant.params.servo_alpha == pytest.approx(0.7)
    assert px4.set(v, "HERO_SERVO_LAG", 1.5)[1]


def test_param_protocol_through_the_link():
    h = Harness("px4")
    h.send(mav.MAVLink_param_request_list_message(1, 1))
    values = h.take("PARAM_VALUE")
    assert [v.param_index for v in values] == list(range(len(values))) and values[0].param_count == len(values)
    h.send(mav.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert h.take("PARAM_VALUE")[0].param_value == pytest.approx(3.0)
    h.send(mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 7.5, mav.MAV_PARAM_TYPE_REAL32))
    echo = h.take("PARAM_VALUE")
    assert echo[0].param_value == pytest.approx(7.5) and h.vehicle.takeoff_height_mm == pytest.approx(7500)
    h.send(mav.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", -3.0, mav.MAV_PARAM_TYPE_REAL32))
    assert h.take("PARAM_VALUE")[0].param_value == pytest.approx(7.5)  # refused: the value in force
    assert h.take("STATUSTEXT")
    h.send(mav.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))
    assert h.take("PARAM_VALUE") == []
    h.send(mav.MAVLink_param_request_read_message(1, 1, b"", 99))
    assert h.take("PARAM_VALUE") == []


# -- mission service ------------------------------------------------------------------------------------------
class FakeMsgs:
    """Mission messages as a ground station with system 255/190 sends them."""

    @staticmethod
    def parse(msg):
        return Decoder().datagram(pack(msg))[0]


def _service(check=lambda item, count: None, **kw):
    stored = []
    svc = MissionService(check, stored.append, lambda: 0, lambda sev, text: ("text", sev, text), **kw)
    return svc, stored


def _items(n):
    return [waypoint(i, HOME, 5 * i, 0, 5) for i in range(n)]


def test_upload_request_and_replace_only_when_complete():
    svc, stored = _service()
    p = FakeMsgs.parse
    out = svc.handle("a", p(mav.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    assert out[0][1].get_type() == "MISSION_REQUEST_INT" and out[0][1].seq == 0
    assert (out[0][1].target_system, out[0][1].target_component) == (255, 190)
    items = _items(3)
    assert svc.handle("a", p(items[0]), 0.1)[0][1].seq == 1
    assert svc.handle("a", p(items[0]), 0.1)[0][1].seq == 1  # duplicate: ask again for the expected one
    assert svc.handle("a", p(items[2]), 0.1)[0][1].seq == 1  # out of order: dropped
    assert stored == []
    assert svc.handle("a", p(items[1]), 0.2)[0][1].seq == 2
    out = svc.handle("a", p(items[2]), 0.3)
    assert out[0][1].get_type() == "MISSION_ACK" and out[0][1].type == mav.MAV_MISSION_ACCEPTED
    assert len(stored) == 1 and [i.seq for i in stored[0]] == [0, 1, 2]
    # our ACK was lost: the ground station sends the last item again and gets the ACK again
    assert svc.handle("a", p(items[2]), 0.5)[0][1].type == mav.MAV_MISSION_ACCEPTED
    assert len(stored) == 1


def test_upload_timeouts_retry_then_give_up_keeping_the_old_mission():
    svc, stored = _service(item_timeout_s=0.25, retries=3)
    p = FakeMsgs.parse
    svc.items = tuple(MissionItem.from_message(p(i)) for i in _items(2))
    svc.handle("a", p(mav.MAVLink_mission_count_message(1, 1, 5, 0)), 0.0)
    assert svc.poll(0.2) == []
    t, requests = 0.0, 0
    while svc.upload is not None and t < 10:
        t += 0.05
        for _, msg in svc.poll(t):
            if isinstance(msg, tuple):
                assert "timed out" in msg[2]
            elif msg.get_type() == "MISSION_REQUEST_INT":
                requests += 1
                assert msg.seq == 0
            else:
                assert msg.type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert requests == 3 and t == pytest.approx(1.0, abs=0.06)
    assert stored == [] and len(svc.items) == 2 and svc.uploads_failed == 1


def test_bad_item_ends_the_upload_with_the_matching_error():
    def check(item, count):
        return (mav.MAV_MISSION_UNSUPPORTED, "DO_SET_SERVO not supported") if item.command == 183 else None

    svc, stored = _service(check)
    p = FakeMsgs.parse
    svc.handle("a", p(mav.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    svc.handle("a", p(_items(1)[0]), 0.0)
    out = svc.handle("a", p(item(1, 183, frame=2)), 0.0)
    assert out[0][1].type == mav.MAV_MISSION_UNSUPPORTED
    assert "Mission item 1" in out[1][1][2]
    assert stored == [] and svc.upload is None


def test_one_upload_at_a_time_and_empty_fence_and_rally():
    svc, stored = _service()
    p = FakeMsgs.parse
    svc.handle("a", p(mav.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    out = svc.handle("b", p(mav.MAVLink_mission_count_message(1, 1, 2, 0)), 0.0)
    assert out[0][1].type == mav.MAV_MISSION_DENIED and out[0][0] == "b"
    assert svc.upload.peer == "a"
    for mission_type in (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
        out = svc.handle("b", p(mav.MAVLink_mission_count_message(1, 1, 2, mission_type)), 0.0)
        assert out[0][1].type == mav.MAV_MISSION_UNSUPPORTED
        out = svc.handle("b", p(mav.MAVLink_mission_request_list_message(1, 1, mission_type)), 0.0)
        assert out[0][1].count == 0 and out[0][1].mission_type == mission_type
        out = svc.handle("b", p(mav.MAVLink_mission_clear_all_message(1, 1, mission_type)), 0.0)
        assert out[0][1].type == mav.MAV_MISSION_ACCEPTED
    out = svc.handle("a", p(mav.MAVLink_mission_count_message(1, 1, 0, 0)), 0.0)  # count 0: a clear
    assert out[0][1].type == mav.MAV_MISSION_ACCEPTED and stored == [()]


def _wire(m):
    """A mission item's fields as they travel (float32 on the wire; NaN equal to NaN)."""
    f32 = lambda v: repr(struct.unpack("<f", struct.pack("<f", v))[0])  # noqa: E731
    return (m.seq, m.frame, m.command, m.autocontinue, f32(m.param1), f32(m.param2), f32(m.param3), f32(m.param4),
            m.x, m.y, f32(m.z), m.mission_type)


def _await(h: Harness, kinds, timeout_s: float):
    """Step until a message of ``kinds`` reaches the ground station (None after ``timeout_s`` of wall clock)."""
    end = h.now + timeout_s
    while h.now < end:
        for i, m in enumerate(h.inbox):
            if m.get_type() in kinds:
                del h.inbox[i]
                return m
        h.step()
    return None


def test_mission_upload_and_download_survive_20_percent_loss_both_ways():
    h = Harness()
    h.loss = 0.2
    items = [waypoint(i, HOME, 3 * i, (i % 5) * 2, 5 + i % 3) for i in range(40)]
    # upload as a ground station does: resend the count or the last item after its own timeout (0.3 s)
    h.send(mav.MAVLink_mission_count_message(1, 1, len(items), 0))
    last, ack = None, None
    for _ in range(2000):
        msg = _await(h, ("MISSION_REQUEST_INT", "MISSION_ACK"), 0.3)
        if msg is None:
            h.send(items[last] if last is not None else mav.MAVLink_mission_count_message(1, 1, len(items), 0))
        elif msg.get_type() == "MISSION_ACK":
            ack = msg
            break
        else:
            last = msg.seq
            h.send(items[msg.seq])
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
    assert h.link.missions.uploads_completed == 1
    count = None
    while count is None:
        h.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
        msg = _await(h, ("MISSION_COUNT",), 0.3)
        count = msg.count if msg is not None else None
    down = []
    while len(down) < count:
        h.send(mav.MAVLink_mission_request_int_message(1, 1, len(down), 0))
        msg = _await(h, ("MISSION_ITEM_INT",), 0.3)
        if msg is not None and msg.seq == len(down):
            down.append(msg)
    assert [_wire(m) for m in down] == [_wire(m) for m in items]
    assert h.lost[0] > 0 and h.lost[1] > 0


def test_a_slow_ground_station_at_speedup_20_is_not_asked_again():
    # 150 ms of wall clock per item is inside the 250 ms timeout, though it is 3 s of simulated time
    h = Harness(speedup=20.0)
    items = [waypoint(i, HOME, 4 * i, 0, 5) for i in range(8)]
    h.send(mav.MAVLink_mission_count_message(1, 1, len(items), 0))
    requested = []
    while True:
        msg = _await(h, ("MISSION_REQUEST_INT", "MISSION_ACK"), 1.0)
        assert msg is not None
        if msg.get_type() == "MISSION_ACK":
            break
        requested.append(msg.seq)
        assert not [m for m in h.run_wall(0.15) if m.get_type() == "MISSION_REQUEST_INT"]  # never asked again
        h.send(items[msg.seq])
    assert msg.type == mav.MAV_MISSION_ACCEPTED and requested == list(range(8))
    assert h.vehicle.time_s == pytest.approx(8 * 0.15 * 20, rel=0.1)


def test_download_from_a_snapshot_and_legacy_items():
    svc, stored = _service()
    p = FakeMsgs.parse
    legacy = p(mav.MAVLink_mission_item_message(1, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0, NAN,
                                                37.4107, -6.0022, 5.0, 0))
    stored_item = MissionItem.from_message(legacy)
    assert stored_item.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # float32 degrees: ~2 cm resolution
    assert (stored_item.x, stored_item.y) == (pytest.approx(374107000, abs=50), pytest.approx(-60022000, abs=50))
    svc.items = (stored_item,)
    assert svc.handle("a", p(mav.MAVLink_mission_request_list_message(1, 1, 0)), 0.0)[0][1].count == 1
    svc.items = ()  # a new mission meanwhile: the download goes on with the old one
    out = svc.handle("a", p(mav.MAVLink_mission_request_message(1, 1, 0, 0)), 0.0)
    assert out[0][1].get_type() == "MISSION_ITEM_INT" and out[0][1].x == stored_item.x and out[0][1].current == 1
    out = svc.handle("a", p(mav.MAVLink_mission_request_int_message(1, 1, 5, 0)), 0.0)
    assert out[0][1].type == mav.MAV_MISSION_INVALID_SEQUENCE


# -- commands ----------------------------------------------------------------------------------------------------
def test_retries_answered_from_memory():
    dedup = CommandDeduplicator()
    take_off = Command(22, (0, 0, 0, NAN, NAN, NAN, 5.0), None, 0, 255, 190)
    assert dedup.retry_result("a", take_off, 0.0) is None
    dedup.remember("a", take_off, 0, 0.0)
    assert dedup.retry_result("a", take_off, 1.0) == 0  # NaN parameters compare equal
    assert dedup.retry_result("b", take_off, 1.0) is None
    assert dedup.retry_result("a", take_off, 10.0) is None
    land = Command(21, (0,) * 7, None, 0, 255, 190)
    dedup.remember("a", land, 0, 1.0)
    assert dedup.retry_result("a", take_off, 1.5) is None  # another action came in between


# -- the link: commands and modes ----------------------------------------------------------------------------------
@pytest.mark.parametrize("flavour", ["px4", "ardupilot", "generic"])
def test_arm_take_off_land_per_flavour(flavour):
    h = Harness(flavour)
    h.step(2)
    hb = h.take("HEARTBEAT")[-1]
    assert hb.autopilot == FLAVOURS[flavour].autopilot and hb.type == mav.MAV_TYPE_HELICOPTER
    if flavour == "ardupilot":
        assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == TR  # not armed
        assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
        assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == TR  # not guided
        assert h.mode("GUIDED") == A
        assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 4.0) == A
    else:
        alt = 4.0 + (HOME.alt_m if flavour == "px4" else 0.0)
        assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt) == A
        assert h.link.mode is Mode.TAKEOFF
    h.run_until(lambda: h.vehicle.phase is FlightPhase.FLYING, 2000)
    assert h.vehicle.airframe.outputs()[2] == pytest.approx(4000, abs=350)
    h.step(2)
    assert h.link.mode is (Mode.GUIDED if flavour == "ardupilot" else Mode.HOLD)
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 5.0) == D  # already flying
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == D  # in the air
    assert h.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, 0) == A
    assert h.link.mode is Mode.LAND
    assert h.mode("AUTO" if flavour == "ardupilot" else "MISSION") == D  # a landing is not aborted
    h.run_until(lambda: h.vehicle.phase is FlightPhase.LANDED, 4000)
    assert not h.vehicle.armed
    assert h.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == D  # not flying


def test_nan_out_of_range_and_unknown_commands():
    h = Harness("px4")
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, NAN) == D
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 3) == D
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, HOME.alt_m - 5) == D
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1e9) == D
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, math.inf) == D  # NaN is the default, inf no height
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, -math.inf) == D
    assert h.command(mav.MAV_CMD_DO_SET_MODE, NAN, NAN, NAN) == D
    assert h.command(mav.MAV_CMD_DO_SET_MODE, 1, 3, 0) == D  # POSCTL: no such mode here
    assert h.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, NAN) == D
    assert h.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, -5) == D
    assert h.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, math.inf) == D
    assert h.command(mav.MAV_CMD_DO_PAUSE_CONTINUE, 7) == D
    assert h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 1000) == D
    assert h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HIGHRES_IMU, 1000) == U
    assert h.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 3) == F  # no mission
    assert h.command(mav.MAV_CMD_MISSION_START, 0, 0) == D  # no mission
    assert h.command(mav.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 37.41, -6.0, 20) == TR  # on the ground
    assert h.command(183, 1, 1500) == U  # DO_SET_SERVO
    assert h.command(31337) == U
    assert h.take("STATUSTEXT")  # each refusal says why
    assert h.vehicle.phase is FlightPhase.LANDED and not h.vehicle.armed


def test_retried_command_is_executed_once():
    h = Harness("px4")
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == A
    h.step(3)
    # MAVSDK raises confirmation on a retry, pymavlink tools do not: both get the first answer
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN, confirmation=1) == A
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == A
    assert h.link.dedup.retries == 2
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 20.0) == D  # a different one: executed


def test_requests_timesync_ping_ftp_and_injected_errors():
    h = Harness("ardupilot")
    assert h.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == A
    version = h.take("AUTOPILOT_VERSION")[0]
    for cap in ("MISSION_INT", "COMMAND_INT", "MAVLINK2", "MISSION_FLOAT", "PARAM_ENCODE_C_CAST"):
        assert version.capabilities & getattr(mav, f"MAV_PROTOCOL_CAPABILITY_{cap}")
    assert not version.capabilities & mav.MAV_PROTOCOL_CAPABILITY_FTP
    assert h.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE) == A
    assert h.take("EXTENDED_SYS_STATE")[0].landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert h.command(mav.MAV_CMD_REQUEST_MESSAGE, 9999) == U
    assert h.command(mav.MAV_CMD_GET_HOME_POSITION) == A
    assert h.take("HOME_POSITION")[0].altitude == int(HOME.alt_m * 1000)
    assert h.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE) == A
    assert h.take("MESSAGE_INTERVAL")[0].interval_us == 100_000
    h.send(mav.MAVLink_timesync_message(0, 123456))
    sync = h.take("TIMESYNC")[0]
    assert sync.ts1 == 123456 and sync.tc1 > 0
    h.send(mav.MAVLink_ping_message(99, 5, 0, 0))
    ping = h.take("PING")[0]
    assert (ping.seq, ping.target_system, ping.target_component) == (5, 255, 190)
    payload = [0] * 251
    payload[0], payload[3] = 7, 4  # seq 7, OpenFileRO
    h.send(mav.MAVLink_file_transfer_protocol_message(0, 1, 1, payload))
    nak = bytes(h.take("FILE_TRANSFER_PROTOCOL")[0].payload)
    assert (nak[0], nak[3], nak[4], nak[5], nak[12]) == (8, 129, 1, 4, 10)  # NAK, FileNotFound
    h.send(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4))
    assert h.take("COMMAND_ACK")[0].result == A and h.link.mode is Mode.GUIDED
    h.vehicle.inject_error(42, 7)
    h.step()
    assert any("DSP error 42 (detail 7)" in t.text for t in h.take("STATUSTEXT"))


def test_command_int_frames_and_standard_modes():
    h = Harness("px4")

    def command_int(command, frame, params=(0, 0, 0, 0), x=0, y=0, z=0.0):
        h.send(mav.MAVLink_command_int_message(1, 1, frame, command, 0, 0, *params, x, y, z))
        ack = [m for m in h.take("COMMAND_ACK") if m.command == command]
        assert len(ack) == 1
        return ack[0].result

    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    # COMMAND_INT's altitude follows its frame: 4 m above home, whatever the flavour's COMMAND_LONG convention
    assert command_int(mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (0, 0, 0, NAN), z=4.0) == A
    h.run_until(lambda: h.vehicle.phase is FlightPhase.FLYING, 2000)
    assert h.vehicle.airframe.outputs()[2] == pytest.approx(4000, abs=350)
    lat, lon = geo(HOME, 6, -4)
    assert command_int(mav.MAV_CMD_DO_REPOSITION, mav.MAV_FRAME_GLOBAL_INT, (-1, 1, 0, NAN), lat, lon,
                       HOME.alt_m + 7.0) == A
    wp = h.vehicle.active or h.vehicle.buffer[0]
    assert (wp.x_mm, wp.y_mm) == pytest.approx(model_xy(HOME, lat, lon), abs=20) and wp.z_mm == pytest.approx(7000)
    assert command_int(mav.MAV_CMD_DO_REPOSITION, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1, 0, 0, 0.0),
                       lat, lon, 3.0) == A
    assert h.vehicle.active is None and [w.z_mm for w in h.vehicle.buffer] == [pytest.approx(3000)]  # replaced
    assert h.command(mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_STANDARD_MODE_POSITION_HOLD) == A
    assert h.link.mode is Mode.HOLD and h.vehicle.hover
    assert h.command(mav.MAV_CMD_DO_SET_STANDARD_MODE, 99) == D
    assert h.command(mav.MAV_CMD_DO_SET_STANDARD_MODE, mav.MAV_STANDARD_MODE_LAND) == A
    assert h.link.mode is Mode.LAND and h.vehicle.phase is FlightPhase.LANDING


def test_protocol_version_handshake():
    from pymavlink.generator.mavcrc import x25crc

    h = Harness("px4")
    for request in ((mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1), (mav.MAV_CMD_REQUEST_MESSAGE, 300)):
        h.link.receive("gcs", Decoder().datagram(pack(mav.MAVLink_command_long_message(1, 1, request[0], 0,
                                                                                         request[1], 0, 0, 0, 0,
                                                                                         0, 0)))[0], 0.0)
        out = [msg for _, msg in h.link.take_output()]
        assert out[0].get_type() == "COMMAND_ACK" and out[0].result == A
        frame = Encoder(1).encode(out[1])
        assert frame[0] == 0xFD and frame[7:10] == bytes([44, 1, 0])  # message id 300, MAVLink 2
        crc = x25crc(frame[1:-2])
        crc.accumulate([217])
        assert crc.crc == frame[-2] | frame[-1] << 8
        assert frame[10:15] == bytes([200, 0, 100, 0, 200])  # 2.0, 1.0, 2.0 (the zero hashes truncated)


def test_messages_for_other_systems_or_components_are_ignored():
    h = Harness("px4")
    h.send(mav.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    h.send(mav.MAVLink_command_long_message(1, 100, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert h.take("COMMAND_ACK") == [] and not h.vehicle.armed
    h.send(mav.MAVLink_command_long_message(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0))  # broadcast
    assert h.take("COMMAND_ACK")[0].result == A and h.vehicle.armed


# -- the link: missions -------------------------------------------------------------------------------------------------
def _square(first_seq=0, alt=5.0):
    pts = [(10, 0), (10, 10), (0, 10)]
    return [waypoint(first_seq + i, HOME, n, e, alt, radius=1.0) for i, (n, e) in enumerate(pts)]


def test_change_speed_binds_to_the_following_waypoints_only():
    h = Harness("px4", Config().override("dsp", buffer_capacity=16))
    h.takeoff_to_hold()
    mission = [waypoint(0, HOME, 10, 0, 5), speed(1, 1.5), waypoint(2, HOME, 10, 10, 5), speed(3, 0.7),
               waypoint(4, HOME, 0, 10, 5), speed(5, -2), waypoint(6, HOME, 0, 0, 5)]
    assert h.upload(mission) == mav.MAV_MISSION_ACCEPTED
    h.vehicle.take_events()
    assert h.mode("MISSION") == A
    h.step(2)
    speeds = {wp.tag.seq: wp.speed_mm_s for wp in [h.vehicle.active, *h.vehicle.buffer] if wp is not None}
    assert speeds == {0: None, 2: pytest.approx(1500.0), 4: pytest.approx(700.0), 6: None}
    h.run_until(lambda: h.link.executor.state == mav.MISSION_STATE_COMPLETE, 8000)
    assert h.reached() == [0, 1, 2, 3, 4, 5, 6]
    # a DO_CHANGE_SPEED command changes the speed from the item flown on
    assert h.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, 1.2) == A and h.vehicle.waypoint_speed_mm_s == 1200


def test_mission_longer_than_the_buffer_flies_through_it_with_jumps():
    h = Harness("px4", Config().override("dsp", buffer_capacity=4))
    h.takeoff_to_hold()
    n = 30
    mission = [waypoint(i, HOME, 3 * (i % 10), 3 * (i // 10), 5) for i in range(n)]
    mission.append(item(n, mav.MAV_CMD_DO_JUMP, frame=2, p1=25, p2=2))  # 25..29 twice more
    assert h.upload(mission) == mav.MAV_MISSION_ACCEPTED
    accepted_before = len([e for e in h.vehicle.take_events() if isinstance(e, WaypointAccepted)])
    assert h.mode("MISSION") == A
    most = 0
    for _ in range(40000):
        h.step()
        most = max(most, h.vehicle.queued)
        if h.link.executor.state == mav.MISSION_STATE_COMPLETE:
            break
    reached = h.reached()
    assert reached == list(range(n)) + [n] + list(range(25, n)) + [n] + list(range(25, n)) + [n]
    assert most <= 4 and accepted_before == 0
    currents = h.take("MISSION_CURRENT")
    assert currents[-1].mission_state == mav.MISSION_STATE_COMPLETE and currents[-1].total == n + 1


def test_takeoff_land_and_rtl_items():
    h = Harness("px4")
    lat, lon = geo(HOME, 8, 0)
    mission = [item(0, mav.MAV_CMD_NAV_TAKEOFF, z=4.0), waypoint(1, HOME, 8, 8, 4),
               item(2, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=2)]
    assert h.upload(mission) == mav.MAV_MISSION_ACCEPTED
    assert h.mode("MISSION") == A
    h.step(5)
    assert h.vehicle.phase is FlightPhase.LANDED  # waits for arming
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    h.run_until(lambda: h.link.executor.state == mav.MISSION_STATE_COMPLETE, 12000)
    assert h.reached() == [0, 1, 2]
    assert h.vehicle.phase is FlightPhase.LANDED and not h.vehicle.armed
    x, y, _ = h.vehicle.airframe.outputs()[:3]
    assert math.hypot(x, y) < 1000  # landed home
    # land at a position
    mission = [item(0, mav.MAV_CMD_NAV_TAKEOFF, z=3.0), item(1, mav.MAV_CMD_NAV_LAND, lat, lon, 0.0)]
    assert h.upload(mission) == mav.MAV_MISSION_ACCEPTED
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    assert h.mode("MISSION") == A
    h.run_until(lambda: h.link.executor.state == mav.MISSION_STATE_COMPLETE, 12000)
    x, y, _ = h.vehicle.airframe.outputs()[:3]
    assert math.hypot(x - model_xy(HOME, lat, lon)[0], y) < 1000


def test_px4_implicit_takeoff_and_ardupilot_needs_a_takeoff_item():
    h = Harness("px4")
    assert h.upload(_square()) == mav.MAV_MISSION_ACCEPTED
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    assert h.mode("MISSION") == A
    h.run_until(lambda: h.link.executor.state == mav.MISSION_STATE_COMPLETE, 12000)
    assert h.reached() == [0, 1, 2]
    a = Harness("ardupilot")
    home_slot = item(0, mav.MAV_CMD_NAV_WAYPOINT, *geo(HOME, 0, 0), HOME.alt_m, frame=mav.MAV_FRAME_GLOBAL)
    assert a.upload([home_slot] + _square(1)) == mav.MAV_MISSION_ACCEPTED
    assert a.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    assert a.mode("AUTO") == D
    assert any("Missing Takeoff" in t.text for t in a.take("STATUSTEXT"))
    takeoff = item(1, mav.MAV_CMD_NAV_TAKEOFF, z=4.0)
    assert a.upload([home_slot, takeoff] + _square(2)) == mav.MAV_MISSION_ACCEPTED
    assert a.mode("AUTO") == A
    a.run_until(lambda: a.link.executor.state == mav.MISSION_STATE_COMPLETE, 12000)
    assert a.reached() == [1, 2, 3, 4]  # the home slot is never flown
    a.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
    assert a.take("MISSION_COUNT")[0].count == 5


def test_ardupilot_empty_mission_downloads_home():
    a = Harness("ardupilot")
    a.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
    assert a.take("MISSION_COUNT")[0].count == 1
    a.send(mav.MAVLink_mission_request_int_message(1, 1, 0, 0))
    home = a.take("MISSION_ITEM_INT")[0]
    assert (home.x, home.y, home.z) == (int(round(HOME.lat_deg * 1e7)), int(round(HOME.lon_deg * 1e7)), HOME.alt_m)


@pytest.mark.parametrize("bad, result", [
    (item(0, 183, frame=2, p1=1, p2=1500), mav.MAV_MISSION_UNSUPPORTED),
    (item(0, 16, frame=mav.MAV_FRAME_LOCAL_NED, z=5), mav.MAV_MISSION_UNSUPPORTED_FRAME),
    (item(0, 16, 950_000_000, 0, 5), mav.MAV_MISSION_INVALID_PARAM5_X),
    (item(0, 16, *geo(HOME, 30_000, 0), 5), mav.MAV_MISSION_INVALID_PARAM5_X),
    (item(0, 16, *geo(HOME, 5, 0), 5000), mav.MAV_MISSION_INVALID_PARAM7),
    (item(0, 16, *geo(HOME, 5, 0), NAN), mav.MAV_MISSION_INVALID_PARAM7),
    (item(0, 16, *geo(HOME, 5, 0), math.inf), mav.MAV_MISSION_INVALID_PARAM7),
    (item(0, 22, *geo(HOME, 5, 0), math.inf), mav.MAV_MISSION_INVALID_PARAM7),  # NaN: the parameter's
    (item(0, 22, *geo(HOME, 5, 0), -math.inf), mav.MAV_MISSION_INVALID_PARAM7),
    (item(0, 16, *geo(HOME, 5, 0), 5, p1=-1), mav.MAV_MISSION_INVALID_PARAM1),
    (item(0, 16, *geo(HOME, 5, 0), 5, p2=-1), mav.MAV_MISSION_INVALID_PARAM2),
    (item(0, 178, frame=2, p1=1, p2=0), mav.MAV_MISSION_INVALID_PARAM2),
    (item(0, 178, frame=2, p1=9, p2=3), mav.MAV_MISSION_INVALID_PARAM1),
    (item(0, 177, frame=2, p1=7, p2=1), mav.MAV_MISSION_INVALID_PARAM1),
    (item(0, 177, frame=2, p1=0, p2=NAN), mav.MAV_MISSION_INVALID_PARAM2),
    (item(0, 19, *geo(HOME, 5, 0), 5, p1=NAN), mav.MAV_MISSION_INVALID_PARAM1),
])
def test_every_refused_item_gets_its_error_and_the_old_mission_stays(bad, result):
    h = Harness("px4")
    good = _square()
    assert h.upload(good) == mav.MAV_MISSION_ACCEPTED
    bad.seq = 1
    assert h.upload([good[0], bad, good[2]]) == result
    assert any("Mission item 1" in t.text for t in h.take("STATUSTEXT"))
    assert [i.x for i in h.link.missions.items] == [i.x for i in good]


def test_pause_continue_reposition_and_set_current():
    h = Harness("px4")
    h.takeoff_to_hold()
    mission = [waypoint(i, HOME, 6 * (i + 1), 0, 5) for i in range(5)]
    assert h.upload(mission) == mav.MAV_MISSION_ACCEPTED
    assert h.mode("MISSION") == A
    h.run_until(lambda: h.link.executor.current == 2, 4000)
    assert h.command(mav.MAV_CMD_DO_PAUSE_CONTINUE, 0) == A
    assert h.link.mode is Mode.HOLD and h.vehicle.hover and h.vehicle.queued > 0
    h.step(40)
    assert h.link.executor.current == 2
    assert h.command(mav.MAV_CMD_DO_PAUSE_CONTINUE, 1) == A and h.link.mode is Mode.MISSION and not h.vehicle.hover
    h.run_until(lambda: h.link.executor.current == 3, 4000)
    lat, lon = geo(HOME, -5, -5)
    assert h.command(mav.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat / 1e7, lon / 1e7, HOME.alt_m + 6) == A
    assert h.link.mode is Mode.GUIDED and h.vehicle.queued + (h.vehicle.active is not None) == 1
    h.run_until(lambda: h.vehicle.waypoint_reached, 4000)
    x, y, z = h.vehicle.airframe.outputs()[:3]
    assert math.hypot(x - model_xy(HOME, lat, lon)[0], y - model_xy(HOME, lat, lon)[1]) < 800
    assert z == pytest.approx(6000, abs=350)
    assert h.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 1) == A
    assert h.take("MISSION_CURRENT")[-1].seq == 1
    assert h.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, 17) == F
    assert h.mode("MISSION") == A
    h.run_until(lambda: h.link.executor.state == mav.MISSION_STATE_COMPLETE, 8000)
    assert h.reached()[-4:] == [1, 2, 3, 4]


def test_upload_during_a_mission_replaces_it_only_when_complete():
    h = Harness("px4")
    h.takeoff_to_hold()
    first = [waypoint(i, HOME, 5 * (i + 1), 0, 5) for i in range(4)]
    assert h.upload(first) == mav.MAV_MISSION_ACCEPTED
    assert h.mode("MISSION") == A
    h.run_until(lambda: h.link.executor.current == 1, 4000)
    # an abandoned upload: count, one item, silence
    h.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    h.send(waypoint(0, HOME, -20, -20, 8))
    h.run_until(lambda: h.link.missions.upload is None, 2000)
    assert h.take("MISSION_ACK")[-1].type == mav.MAV_MISSION_OPERATION_CANCELLED
    assert h.link.mode is Mode.MISSION and h.link.executor.items[0].x == first[0].x
    h.run_until(lambda: h.link.executor.state == mav.MISSION_STATE_COMPLETE, 8000)
    assert h.reached()[-4:] == [0, 1, 2, 3]


def test_rtl_and_land_modes_and_forced_disarm():
    h = Harness("generic")
    h.takeoff_to_hold()
    lat, lon = geo(HOME, 10, 10)
    assert h.command(mav.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat / 1e7, lon / 1e7, HOME.alt_m + 5) == A
    h.run_until(lambda: h.vehicle.waypoint_reached, 4000)
    assert h.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == A and h.link.mode is Mode.RTL
    h.run_until(lambda: h.vehicle.phase is FlightPhase.LANDED, 8000)
    x, y, _ = h.vehicle.airframe.outputs()[:3]
    assert math.hypot(x, y) < 800
    h.takeoff_to_hold()
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == A  # forced: it falls
    assert not h.vehicle.armed
    h.run_until(lambda: h.vehicle.phase is FlightPhase.LANDED, 4000)


# -- the mode machine ---------------------------------------------------------------------------------------------
def test_the_mode_machine_has_a_transition_for_every_ground_request_and_errors_on_impossible_ones():
    from protocol.mavlink.commands import Refused
    from protocol.mavlink.modes import TRANSITIONS, ModeError, ModeMachine, Request

    ground = [r for r in Request if r not in (Request.ARMED, Request.AIRBORNE, Request.HOME_REACHED)]
    for mode in Mode:
        for phase in FlightPhase:
            for request in ground:
                assert (mode, phase, request) in TRANSITIONS, (mode, phase, request)
    machine = ModeMachine(Mode.HOLD)
    with pytest.raises(ModeError):
        machine.plan(FlightPhase.FLYING, Request.ARMED)  # armed in the air: impossible, not a fall-through
    with pytest.raises(Refused) as refused:
        machine.plan(FlightPhase.LANDING, Request.MISSION)
    assert "cannot be aborted" in refused.value.reason
    assert machine.commit(Request.PAUSE, Mode.HOLD) is None and machine.resume is None  # HOLD already
    machine.mode = Mode.MISSION
    assert machine.commit(Request.PAUSE, Mode.HOLD) is Mode.MISSION and machine.resume is Mode.MISSION
    assert machine.commit(Request.LAND, Mode.LAND) is Mode.HOLD and machine.resume is None
