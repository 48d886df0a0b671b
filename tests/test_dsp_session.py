"""The DSP side of the PCComm link without any port: DspSession over a real Vehicle, lockstep.

Frames go in as bytes through the codec's Receiver (or as decoded messages),
the vehicle steps in lockstep, and what the session sends is compared with
the spec -- including its test vectors byte for byte. Also here, because
they need no port either: the transport's outbox (state frames dropped
first) and the clock's servicing of queued calls between steps.
"""

import logging
import math
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import step, step_until
from model.units import Home, rad_to_steps
from protocol.dsp import (
    CartesianWaypoint,
    ClearWaypoints,
    ClearWaypointsAck,
    Direction,
    ErrorReport,
    FlowControl,
    GeoWaypoint,
    Hover,
    HoverAck,
    Ping,
    PingAck,
    ReadPort,
    ReadPortAck,
    Receiver,
    Resume,
    ResumeAck,
    StateReport,
    StateTxOff,
    StateTxOffAck,
    StateTxOn,
    StateTxOnAck,
    WritePort16,
    WritePort16Ack,
    WritePort32,
    WritePort32Ack,
    encode,
    encode_frame,
)
from protocol.dsp.session import DspSession, state_report
from protocol.dsp.transport import Outbox
from sitl.runtime.clock import LockstepClock, PacedClock
from sitl.runtime.config import Config
from sitl.core.events import ErrorInjected
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import Simulation, build_vehicle
from sitl.core.vehicle import DspState, FlightPhase

HOME = Home(37.4106, -6.0023, 0.0)
FLUSH = bytes(256)  # completes any frame a '$' in garbage may have opened (see test_dsp_codec)


def make(capacity=16, **dsp):
    config = Config().override("dsp", buffer_capacity=capacity, **dsp)
    vehicle = build_vehicle(config, home=HOME)
    session = DspSession(vehicle)
    session.start()
    return vehicle, session


def feed(session, data: bytes, rx=None):
    """Bytes from the Bridge into the session; returns what it answers."""
    rx = rx or Receiver(Direction.PC_TO_DSP)
    session.receive_all(rx.feed(data))
    return session.take_outgoing()


def fly(vehicle, session):
    assert session.receive(WritePort16(10121, 1)) is None
    session.take_outgoing()
    step_until(vehicle, session, lambda v: v.flying, 30)


def hexb(text):
    return bytes.fromhex(text)


# --------------------------------------------------------------------------- the spec's vectors


def test_start_up_sends_flow_control_and_no_state():
    vehicle, session = make()
    session2 = DspSession(vehicle)
    session2.start()
    assert session2.take_outgoing() == [FlowControl(True)]
    assert [m for m in step(vehicle, session, 10) if isinstance(m, StateReport)] == []


def test_pc_to_dsp_vectors_are_executed_and_answered_byte_for_byte():
    vehicle, session = make()
    session.take_outgoing()
    rx = Receiver(Direction.PC_TO_DSP)
    # PV_WRITE16 port 10000 value 0x007F -> the spec's ack vector
    assert [encode(m) for m in feed(session, hexb("24 43 05 01 10 27 7F 00 01"), rx)] == [
        hexb("24 41 05 01 10 27 7F 00 03")]
    # PV_WRITE32 port 10119 value 1500
    assert feed(session, hexb("24 43 07 02 87 27 DC 05 00 00 25"), rx) == [WritePort32Ack(10119, 1500)]
    assert vehicle.waypoint_speed_mm_s == 1500
    # PV_READ port 10119 -> the spec's ack vector (value widened to i32)
    assert [encode(m) for m in feed(session, hexb("24 43 03 03 87 27 09"), rx)] == [
        hexb("24 41 07 03 87 27 DC 05 00 00 26")]
    # STATE_TX_ON, HOVER, PING
    assert feed(session, hexb("24 43 01 10 AC"), rx) == [StateTxOnAck()] and session.state_tx
    assert feed(session, hexb("24 43 01 20 9C"), rx) == [HoverAck()] and vehicle.hover
    assert feed(session, hexb("24 43 05 30 EF BE AD DE 50"), rx) == [PingAck(0xDEADBEEF, vehicle.dsp_time_ms)]
    # waypoint, geographic: at home, 10 m up; never acknowledged
    assert feed(session, hexb("24 47 10 90 67 4C 16 28 1F 6C FC 10 27 00 00 00 00 00 00 6A"), rx) == []
    wp = vehicle.buffer[-1]
    assert abs(wp.x_mm) < 1 and abs(wp.y_mm) < 1 and wp.z_mm == pytest.approx(10000)
    assert wp.heading_steps == 0
    # waypoint, cartesian: east 5, north -2.5, up 3 (model frame: x North, y West), heading 1.5 rad
    assert feed(session, hexb("24 58 10 00 00 A0 40 00 00 20 C0 00 00 40 40 00 00 C0 3F 59"), rx) == []
    wp = vehicle.buffer[-1]
    assert (wp.x_mm, wp.y_mm, wp.z_mm) == pytest.approx((-2500, -5000, 3000))
    assert wp.heading_steps == pytest.approx(rad_to_steps(1.5))
    # PV_WRITE16 port 10121 value 1: take off (reads 1 while taking off)
    assert feed(session, hexb("24 43 05 01 89 27 01 00 06"), rx) == [WritePort16Ack(10121, 1)]
    assert vehicle.phase is FlightPhase.TAKING_OFF


def test_dsp_to_pc_vectors_flow_control_and_error():
    vehicle, session = make(capacity=1)
    session.take_outgoing()
    out = feed(session, encode(GeoWaypoint(374106000, -60023000, 3000, 0.0)))
    assert [encode(m) for m in out] == [hexb("24 46 01 00 B9")]  # flow control: buffer full
    out = feed(session, hexb("24 43 01 10 AD"))  # STATE_TX_ON with a wrong checksum
    assert [encode(m) for m in out] == [hexb("24 45 04 01 00 00 00 B6")]  # error 1, detail 0


def test_state_vector_from_a_dsp_state():
    state = DspState(dsp_time_ms=1234, lat_e7=374106000, lon_e7=-60023000, alt_mm=2000,
                     v_north_mm_s=0, v_east_mm_s=0, v_up_mm_s=0, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0,
                     wx_rad_s=0.0, wy_rad_s=0.0, wz_rad_s=0.0, rotor_rpm=1350, servos=(0, 0, 0, 0, 0),
                     flying=True, waypoint_reached=False, hover=False, queued=3, capacity=16)
    assert encode(state_report(state, 0x0041)) == hexb(
        "24 53 17 41 00 D2 04 00 00 90 67 4C 16 28 1F 6C FC D0 07 00 00 01 00 00 03 10 8C")


# --------------------------------------------------------------------------- commands


def test_every_command_gets_exactly_one_ack():
    vehicle, session = make()
    session.take_outgoing()
    cases = [
        (WritePort16(10000, 0x41), WritePort16Ack(10000, 0x41)),
        (ReadPort(10000), ReadPortAck(10000, 0x41)),
        (WritePort32(10119, 2500), WritePort32Ack(10119, 2500)),
        (ReadPort(10121), ReadPortAck(10121, 0)),
        (ReadPort(10122), ReadPortAck(10122, 0)),
        (WritePort16(10121, 0), WritePort16Ack(10121, 0)),  # 0 changes nothing
        (WritePort16(10122, 0), WritePort16Ack(10122, 0)),
        (StateTxOn(), StateTxOnAck()),
        (StateTxOff(), StateTxOffAck()),
        (Hover(), HoverAck()),
        (Resume(), ResumeAck()),
        (ClearWaypoints(), ClearWaypointsAck(0)),
        (Ping(0), PingAck(0, 0)),
        (Ping(0xFFFFFFFF), PingAck(0xFFFFFFFF, 0)),
    ]
    for command, ack in cases:
        session.receive(command)
        assert session.take_outgoing() == [ack], command
    assert vehicle.phase is FlightPhase.LANDED and session.stats.acks == len(cases)


def test_clear_acks_the_count_including_the_active_waypoint():
    vehicle, session = make()
    for k in range(3):
        session.receive(CartesianWaypoint(k + 1.0, 0.0, 3.0, 0.0))
    fly(vehicle, session)
    step_until(vehicle, session, lambda v: v.active is not None, 5)
    assert vehicle.queued == 2
    session.receive(ClearWaypoints())
    assert session.take_outgoing() == [ClearWaypointsAck(3)]
    assert vehicle.queued == 0 and vehicle.active is None


def test_ping_carries_the_dsp_time_as_u32():
    vehicle, session = make()
    step(vehicle, session, 7)
    session.receive(Ping(5))
    assert session.take_outgoing() == [PingAck(5, 350)]
    vehicle.steps = 2**32 // vehicle.period_ms + 100  # dsp_time wraps on the wire (u32 ms: 49.7 days)
    session.receive(Ping(6))
    assert session.take_outgoing() == [PingAck(6, vehicle.dsp_time_ms - 2**32)]
    assert 0 < vehicle.dsp_time_ms - 2**32 < 10_000


# --------------------------------------------------------------------------- refusals 1..10


def test_each_refusal_is_one_error_frame_no_ack_nothing_changed_and_logged(caplog):
    caplog.set_level(logging.WARNING, logger="sitl.dsp")
    vehicle, session = make(capacity=1)
    session.take_outgoing()

    def refused(data_or_message, code, detail):
        if isinstance(data_or_message, bytes):
            out = feed(session, data_or_message)
        else:
            session.receive(data_or_message)
            out = session.take_outgoing()
        assert out == [ErrorReport(code, detail)], data_or_message
        record = caplog.records[-1]
        assert record.name == "sitl.dsp" and record.levelno == logging.WARNING
        assert f"error {code}" in record.getMessage()

    refused(hexb("24 43 01 10 AD"), 1, 0)                               # checksum
    refused(encode_frame(ord("Z"), b"\x01"), 2, ord("Z"))                # unknown frame type
    refused(encode_frame(ord("C"), bytes([0x30, 1, 2])), 3, 0x30)       # PING with 2 bytes of token
    refused(encode_frame(ord("C"), b""), 3, ord("C"))                   # command without a code
    refused(encode_frame(ord("G"), bytes(12)), 3, ord("G"))             # waypoint too short
    refused(encode_frame(ord("C"), b"\x77"), 4, 0x77)                   # unknown command
    refused(ReadPort(9999), 5, 9999)                                     # unknown port
    refused(WritePort16(4, 1), 5, 4)
    refused(WritePort32(10001, 1), 5, 10001)
    refused(WritePort16(10000, 0x100), 6, 10000)                        # mask with unknown bits (0x80: health)
    assert session.ports.state_mask == 0x7F
    refused(WritePort16(10119, 5), 6, 10119)                            # 32-bit port, 16-bit command
    refused(WritePort32(10000, 1), 6, 10000)                            # 16-bit port, 32-bit command
    refused(WritePort32(10119, 0), 6, 10119)                            # speed must be > 0
    refused(WritePort32(10119, -5), 6, 10119)
    assert vehicle.waypoint_speed_mm_s == 1000
    refused(WritePort16(10121, 2), 6, 10121)                            # take-off takes 0 or 1
    refused(WritePort16(10122, 1), 9, 10122)                            # landing on the ground
    refused(CartesianWaypoint(math.nan, 0.0, 3.0, 0.0), 10, 0)          # not finite
    refused(CartesianWaypoint(0.0, 0.0, 3.0, math.inf), 10, 0)
    refused(GeoWaypoint(910_000_000, 0, 3000, 0.0), 10, 0)              # latitude out of range
    refused(CartesianWaypoint(30_000.0, 0.0, 3.0, 0.0), 10, 0)          # too far from home
    refused(GeoWaypoint(374106000, -60023000, -5000, 0.0), 10, 0)       # below home
    assert vehicle.queued == 0
    session.receive(CartesianWaypoint(1.0, 1.0, 3.0, 0.0))
    assert session.take_outgoing() == [FlowControl(False)]
    refused(CartesianWaypoint(2.0, 2.0, 3.0, 0.0), 7, 0)                # buffer full: not queued
    assert vehicle.queued == 1 and vehicle.buffer[0].x_mm == pytest.approx(1000)
    fly(vehicle, session)
    refused(WritePort16(10121, 1), 8, 10121)                            # take-off while flying
    assert session.stats.acks == 1 and session.stats.refusals + session.stats.frame_errors == 23


def test_framing_error_logging_is_rate_limited(caplog):
    caplog.set_level(logging.WARNING, logger="sitl.dsp")
    vehicle, session = make()
    out = feed(session, hexb("24 43 01 10 AD") * 500)
    assert out[1:] == [ErrorReport(1, 0)] * 500  # every error is answered
    assert 1 <= len([r for r in caplog.records if "frame refused" in r.getMessage()]) <= 20


# --------------------------------------------------------------------------- flow control and state


def test_flow_control_drops_when_full_before_the_next_answer_and_returns_with_room():
    vehicle, session = make(capacity=2)
    session.take_outgoing()
    session.receive(CartesianWaypoint(0.0, 1.0, 3.0, 0.0))
    assert session.take_outgoing() == []
    session.receive_all([CartesianWaypoint(0.0, 2.0, 3.0, 0.0), Ping(1)])
    assert session.take_outgoing() == [FlowControl(False), PingAck(1, 0)]  # before the PING's ack
    fly(vehicle, session)
    out = step_until(vehicle, session, lambda v: v.active is not None, 5)
    assert [m for m in out if isinstance(m, FlowControl)][-1] == FlowControl(True)


def test_flow_control_is_sent_once_on_change_and_repeated_every_simulated_second():
    vehicle, session = make(capacity=2)
    session.take_outgoing()
    out = step(vehicle, session, 100)  # 5 s, nothing changes
    flows = [m for m in out if isinstance(m, FlowControl)]
    assert flows == [FlowControl(True)] * 5
    session.receive_all([CartesianWaypoint(0.0, 1.0, 3.0, 0.0), CartesianWaypoint(0.0, 2.0, 3.0, 0.0)])
    assert session.take_outgoing() == [FlowControl(False)]
    out = step(vehicle, session, 40)
    assert [m for m in out if isinstance(m, FlowControl)] == [FlowControl(False)] * 2
    session.receive(ClearWaypoints())
    assert session.take_outgoing() == [ClearWaypointsAck(2), FlowControl(True)]


def test_flow_control_change_made_by_someone_else_is_sent_after_the_step():
    vehicle, session = make(capacity=1)
    session.take_outgoing()
    vehicle.push_waypoint(vehicle.enu_waypoint(0.0, 1.0, 3.0, 0.0))  # another transport, say
    assert step(vehicle, session) == [FlowControl(False)]


def test_state_stream_follows_the_mask_and_the_control_period():
    vehicle, session = make()
    session.receive_all([WritePort16(10000, 0x41), StateTxOn()])
    session.take_outgoing()
    states = [m for m in step(vehicle, session, 10) if isinstance(m, StateReport)]
    assert [s.dsp_time_ms for s in states] == [50 * k for k in range(1, 11)]
    for s in states:
        assert s.mask == 0x41 and s.position is not None and s.status is not None
        assert s.velocity is s.attitude is s.rates is s.rotor is s.servos is None
        assert abs(s.position.lat_e7 - 374106000) < 10 and abs(s.position.lon_e7 - -60023000) < 10  # GPS noise
        assert (s.status.flying, s.status.queued, s.status.capacity) == (0, 0, 16)
    session.receive(WritePort16(10000, 0))
    session.take_outgoing()
    (s,) = [m for m in step(vehicle, session) if isinstance(m, StateReport)]
    assert s.mask == 0 and s.position is None
    assert len(encode(s)) == 4 + 6
    session.receive(StateTxOff())
    session.take_outgoing()
    assert [m for m in step(vehicle, session, 5) if isinstance(m, StateReport)] == []


def test_state_positions_are_what_the_vehicle_believes():
    vehicle, session = make()
    session.receive_all([StateTxOn(), WritePort16(10121, 1), CartesianWaypoint(3.0, 4.0, 3.0, 0.5)])
    session.take_outgoing()
    checked = 0
    for _ in range(400):
        (s,) = [m for m in step(vehicle, session) if isinstance(m, StateReport)]
        x, y, z = vehicle.airframe.estimated_outputs()[:3]
        lat, lon = HOME.to_geographic(x, y)
        assert abs(s.position.lat_e7 - lat * 1e7) <= 0.5 and abs(s.position.lon_e7 - lon * 1e7) <= 0.5
        assert abs(s.position.alt_mm - z) <= 0.5
        assert s.status.flying == int(vehicle.flying) and s.status.queued == vehicle.queued
        checked += 1
    assert checked == 400 and vehicle.waypoint_reached


def test_injected_error_is_sent_after_the_step():
    vehicle, session = make()
    session.take_outgoing()
    vehicle.inject_error(42)
    vehicle.inject_error(300, 7)
    assert step(vehicle, session) == [ErrorReport(42, 0), ErrorReport(300, 7)]
    session.after_step([ErrorInjected(0, 65535, 65535)])
    assert session.take_outgoing() == [ErrorReport(65535, 65535)]


# --------------------------------------------------------------------------- the waypoint-speed port


def _horizontal_speed(vehicle):
    s = vehicle.dsp_state()
    return math.hypot(s.v_north_mm_s, s.v_east_mm_s)


def _cruising_speed(vehicle, session, steady_steps=20, window=40):
    """The reported horizontal speed averaged over ``window`` steps once the reference has held
    its speed (within 0.1 % a step) for ``steady_steps`` (the leg may start with a stop, and the
    estimate is noisy; a smoothed reference leaves a stop by steps far below 1 mm/s)."""
    def ref_speed(v):
        r = v.airframe.reference()
        return math.hypot(r[3], r[4])

    held, last = 0, ref_speed(vehicle)
    for _ in range(800):
        step(vehicle, session, 1)
        now = ref_speed(vehicle)
        held = held + 1 if now > 0 and abs(now - last) < 1e-3 * now else 0
        last = now
        if held >= steady_steps:
            break
    assert held >= steady_steps, "the reference never settled at a cruise speed"
    speeds = []
    for _ in range(window):
        step(vehicle, session, 1)
        speeds.append(_horizontal_speed(vehicle))
    return sum(speeds) / len(speeds)


def test_waypoint_speed_in_force_applies_to_the_waypoint_flown_now():
    vehicle, session = make()
    session.receive(WritePort32(10119, 500))
    # Queued while 500 is in force, at 40 m and then back home.
    session.receive_all([CartesianWaypoint(0.0, 40.0, 3.0, 0.0), CartesianWaypoint(0.0, 0.0, 3.0, 0.0)])
    fly(vehicle, session)
    step_until(vehicle, session, lambda v: v.active is not None and v.airframe.phase == 2, 20)
    assert _cruising_speed(vehicle, session) == pytest.approx(500, rel=0.1)
    active = vehicle.active
    session.receive(WritePort32(10119, 1500))  # the waypoint being flown speeds up
    assert session.take_outgoing() == [WritePort32Ack(10119, 1500)]
    assert _cruising_speed(vehicle, session) == pytest.approx(1500, rel=0.1)
    assert vehicle.active is active
    # The next waypoint arrived when 500 was in force; it is flown at what is in force then.
    session.receive(WritePort32(10119, 800))
    step_until(vehicle, session, lambda v: v.active is not active and v.active is not None, 60)
    step_until(vehicle, session, lambda v: v.airframe.phase == 2, 20)
    assert _cruising_speed(vehicle, session) == pytest.approx(800, rel=0.1)


# --------------------------------------------------------------------------- properties

_valid_frames = st.one_of(
    st.sampled_from([encode(m) for m in (
        StateTxOn(), StateTxOff(), Hover(), Resume(), ClearWaypoints(), ReadPort(10119), ReadPort(10000),
        WritePort16(10000, 0x7F), WritePort16(10000, 0x41), WritePort32(10119, 1500))]),
    st.builds(lambda p, v: encode(WritePort16(p, v)), st.sampled_from([0, 10000, 10119, 10121, 10122, 65535]),
              st.integers(0, 0xFFFF)),
    st.builds(lambda p, v: encode(WritePort32(p, v)), st.sampled_from([10000, 10119, 10121]),
              st.integers(-2**31, 2**31 - 1)),
    st.builds(lambda *a: encode(GeoWaypoint(*a)), st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1),
              st.integers(-2**31, 2**31 - 1), st.floats(width=32)),
    st.builds(lambda *a: encode(CartesianWaypoint(*a)), *[st.floats(width=32)] * 4),
    st.builds(lambda t, p: encode_frame(t, p), st.integers(0, 255), st.binary(max_size=20)),
)
_streams = st.lists(st.one_of(st.binary(max_size=64), _valid_frames), max_size=30).map(b"".join)
_vehicle_for_properties = build_vehicle(Config().override("dsp", buffer_capacity=4), home=HOME)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stream=_streams, cuts=st.lists(st.integers(0, 2000), max_size=6), token=st.integers(0, 2**32 - 1))
def test_arbitrary_bytes_never_crash_and_a_ping_after_them_is_answered(stream, cuts, token):
    vehicle = _vehicle_for_properties
    session = DspSession(vehicle)
    session.start()
    rx = Receiver(Direction.PC_TO_DSP)
    data = stream + FLUSH + encode(Ping(token))
    bounds = sorted({0, len(data), *(c for c in cuts if c < len(data))})
    for a, b in zip(bounds, bounds[1:]):
        session.receive_all(rx.feed(data[a:b]))
        vehicle.step()
        session.after_step(vehicle.take_events())
    out = session.take_outgoing()
    assert isinstance(out[-1], (PingAck, StateReport, FlowControl))
    acks = [m for m in out if isinstance(m, PingAck)]
    assert acks and acks[-1].token == token
    for message in out:
        encode(message)  # everything the session says is encodable


# --------------------------------------------------------------------------- outbox


def test_outbox_drops_the_oldest_state_frame_first_and_never_anything_else():
    box = Outbox(max_states=2)
    box.put(b"s1", True)
    box.put(b"a1")
    box.put(b"s2", True)
    box.put(b"s3", True)
    for k in range(1000):
        box.put(b"e", False)
    assert box.dropped_states == 1
    assert box.take(0) == b"a1s2s3" + b"e" * 1000
    assert box.take(0) == b""
    box.put(b"f")
    box.close()
    assert box.take(0) == b"f" and box.take(0) is None


# --------------------------------------------------------------------------- the clock services between steps


class _Steps(Participant):
    def __init__(self):
        self.started = threading.Event()

    def after_step(self, sim, events):
        self.started.set()


def test_paced_clock_runs_the_service_when_notified_and_keeps_its_deadline():
    clock = PacedClock(0.2, 1.0)
    calls = []
    clock.start()
    clock.notify()
    t0 = time.monotonic()
    assert clock.wait_for_step(1, lambda: calls.append(time.monotonic()))
    assert len(calls) == 1 and calls[0] - t0 < 0.1  # at once, not at the deadline
    assert time.monotonic() - clock._t0 >= 0.2 - 1e-3  # and then it waited for the deadline
    clock.notify()
    clock.interrupt()
    assert not clock.wait_for_step(2, lambda: calls.append(0))
    assert len(calls) == 1


def test_lockstep_clock_is_not_stopped_by_a_notify():
    clock = LockstepClock(0.05)
    clock.notify()
    assert clock.wait_for_step(1, lambda: pytest.fail("lockstep never services between steps"))
    clock.interrupt()
    assert not clock.wait_for_step(2)


def test_call_soon_runs_between_steps_under_a_paced_clock():
    vehicle = build_vehicle(Config(), home=HOME)
    probe = _Steps()
    sim = Simulation(vehicle, PacedClock(vehicle.period_ms / 1000, 0.05), [probe])  # 1 s per step
    thread = threading.Thread(target=sim.run)
    thread.start()
    try:
        assert probe.started.wait(5)
        ran = threading.Event()
        seen = []
        sim.call_soon(lambda v: (seen.append(v.steps), ran.set()))
        assert ran.wait(0.5), "the call waited for the next step"
        assert seen == [1]
    finally:
        sim.stop()
        thread.join(5)
    assert not thread.is_alive()


def test_lockstep_runs_are_unchanged_by_call_soon():
    def flight(with_calls):
        vehicle = build_vehicle(Config(), home=HOME)
        sim = Simulation(vehicle, LockstepClock(0.05), [], duration_s=20)
        vehicle.take_off()
        if with_calls:
            for _ in range(5):
                sim.call_soon(lambda v: None)
        sim.run()
        return np.array(vehicle.airframe.outputs())

    np.testing.assert_array_equal(flight(False), flight(True))


# --------------------------------------------------------------------------- sitl-tools bridge's command language


@pytest.mark.parametrize("line, message", [
    ("mask 0x7f", WritePort16(10000, 0x7F)),
    ("state on", StateTxOn()),
    ("STATE off", StateTxOff()),
    ("speed 1500", WritePort32(10119, 1500)),
    ("takeoff", WritePort16(10121, 1)),
    ("land  # comment", WritePort16(10122, 1)),
    ("hover", Hover()),
    ("resume", Resume()),
    ("clear", ClearWaypoints()),
    ("ping 0xDEADBEEF", Ping(0xDEADBEEF)),
    ("read 10119", ReadPort(10119)),
    ("write16 10000 65", WritePort16(10000, 65)),
    ("write32 10119 -1", WritePort32(10119, -1)),
    ("geo 37.4106 -6.0023 10 0", GeoWaypoint(374106000, -60023000, 10000, 0.0)),
    ("xyz 5 -2.5 3 1.5", CartesianWaypoint(5.0, -2.5, 3.0, 1.5)),
])
def test_bridge_tool_commands_encode_the_spec_messages(line, message):
    from tools.bridge import parse_command

    assert parse_command(line).message == message


def test_bridge_tool_raw_frame_and_malformed_lines():
    from tools.bridge import parse_command

    assert parse_command("raw 24 43 01 10 AC").data == hexb("24 43 01 10 AC")
    assert parse_command("frame C 10").data == hexb("24 43 01 10 AC")
    assert parse_command("frame 0x5A").data == encode_frame(0x5A, b"")
    assert parse_command("wait queued 3").arg == ("queued", 3)
    assert parse_command("wait ack ping").arg == ("ack", 0x30)
    assert parse_command("").kind == "empty" and parse_command("q").kind == "quit"
    for bad in ("fly", "mask", "mask 0x10000", "state maybe", "ping -1", "geo 1 2", "raw zz", "wait soon",
                "wait queued", "sleep -1", "write16 1", "geo 400 0 0 0"):
        with pytest.raises(ValueError):
            parse_command(bad)
