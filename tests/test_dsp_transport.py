"""The dsp transport over real pseudo-terminals, pyserial on both ends.

In-process: the transport runs in a Simulation thread at a high speed-up,
and a BridgeClient (pyserial on the pty's slave path) drives it with frames
only. Subprocess: the real ``sitl --transport dsp --port pty`` for the
command-line and console paths, and ``sitl-tools bridge`` against it.
Every wait is on a condition with a bounded timeout.
"""

import logging
import math
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from conftest import HOME, WAIT_S, Process, make_vehicle
from protocol.dsp import (
    CartesianWaypoint,
    ClearWaypoints,
    ClearWaypointsAck,
    Direction,
    ErrorReport,
    FlowControl,
    FrameError,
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
    StateTxOn,
    StateTxOnAck,
    WritePort16,
    WritePort16Ack,
    WritePort32,
    WritePort32Ack,
    encode,
    encode_frame,
)
from protocol.dsp.bridge import BridgeClient
from protocol.dsp.serial_port import PtyPort
from protocol.dsp.transport import DspTransport
from sitl.runtime.clock import make_clock
from sitl.runtime.config import Config
from sitl.core.errors import ErrorCode
from sitl.core.events import WaypointAccepted, WaypointReached, WaypointStarted
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import Simulation

BOGUS = bytes([0x24, ord("C"), 0xFF])  # what noise leaves: a '$', a type and a large len


class Probe(Participant):
    """Records, in the simulation thread, what the vehicle did: believed positions by DSP time, waypoint events."""

    name = "probe"

    def __init__(self):
        self.lock = threading.Condition()
        self.positions = {}
        self.events = []

    def after_step(self, sim, events):
        v = sim.vehicle
        x, y, z = v.airframe.estimated_outputs()[:3]  # what it reports: its estimate
        with self.lock:
            self.positions[v.dsp_time_ms] = (x, y, z)
            self.events += [e for e in events if isinstance(e, (WaypointAccepted, WaypointStarted, WaypointReached))]
            self.lock.notify_all()

    def wait_until(self, predicate, timeout=WAIT_S, what="the condition"):
        """Wait, re-checking after every step, until ``predicate()`` holds."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while not predicate():
                left = deadline - time.monotonic()
                assert left > 0, f"{what} not within {timeout} s"
                self.lock.wait(left)

    def of(self, kind):
        with self.lock:
            return [e for e in self.events if isinstance(e, kind)]


class Running:
    def __init__(self, sim, transport, probe, thread):
        self.sim, self.transport, self.probe, self.thread = sim, transport, probe, thread
        self.vehicle = sim.vehicle

    def bridge(self, **kwargs):
        return BridgeClient.open(self.transport.path, **kwargs)

    def on_sim(self, fn):
        """``fn(vehicle)`` run in the simulation thread; its result."""
        done, box = threading.Event(), []
        self.sim.call_soon(lambda v: (box.append(fn(v)), done.set()))
        assert done.wait(WAIT_S)
        return box[0]


@contextmanager
def running(speedup=100.0, port="pty", stall_s=0.5, **dsp):
    config = Config().override("dsp", **dsp) if dsp else Config()
    vehicle = make_vehicle(config=config)
    transport = DspTransport(port, announce=None, stall_s=stall_s)
    probe = Probe()
    sim = Simulation(vehicle, make_clock(config.period_s, speedup), [transport, probe])
    errors = []

    def run():
        try:
            sim.run()
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    thread = threading.Thread(target=run, name="simulation", daemon=True)
    transport.open()
    thread.start()
    try:
        yield Running(sim, transport, probe, thread)
        assert thread.is_alive(), f"the simulation stopped: {errors}"
    finally:
        sim.stop("test done")
        thread.join(WAIT_S)
    assert not thread.is_alive() and not errors, errors


def acks_and_errors(bridge, since):
    return [m for m in bridge.messages(since=since) if not isinstance(m, (StateReport, FlowControl))]


def wait_status(bridge, pred, what, timeout=WAIT_S):
    return bridge.wait_for_state(lambda s: s.status is not None and pred(s.status), timeout, what=what)


# --------------------------------------------------------------------------- the spec's vectors


VECTOR_ANSWERS = [
    ("24 43 05 01 10 27 7F 00 01", "24 41 05 01 10 27 7F 00 03"),     # mask: the spec's ack vector
    ("24 43 07 02 87 27 DC 05 00 00 25", encode(WritePort32Ack(10119, 1500)).hex()),
    ("24 43 03 03 87 27 09", "24 41 07 03 87 27 DC 05 00 00 26"),     # read speed: the spec's vector
    ("24 43 01 10 AC", encode(StateTxOnAck()).hex()),
    ("24 43 01 20 9C", encode(HoverAck()).hex()),
    ("24 43 01 21 9B", encode(ResumeAck()).hex()),
]


def test_spec_vectors_both_ways_byte_for_byte():
    with running(buffer_capacity=1) as r, r.bridge(keep_raw=True) as bridge:
        for sent, answer in VECTOR_ANSWERS:
            mark = bridge.cursor
            bridge.send_raw(bytes.fromhex(sent))
            bridge.wait_for(lambda m: not isinstance(m, (StateReport, FlowControl)), WAIT_S, mark)
            assert bytes.fromhex(answer) in bridge.raw_bytes(), sent
        # PING token 0xDEADBEEF: the token back, and the DSP time
        mark = bridge.cursor
        bridge.send_raw(bytes.fromhex("24 43 05 30 EF BE AD DE 50"))
        ack = bridge.wait_for_type(PingAck, WAIT_S, mark)
        assert ack.token == 0xDEADBEEF and ack.dsp_time_ms % 50 == 0
        assert encode(ack) in bridge.raw_bytes() and encode(ack).startswith(bytes.fromhex("24 41 09 30 EF BE AD DE"))
        # the simulator's own state frames with mask 0x0041 have the layout of the spec's state vector
        bridge.request(WritePort16(10000, 0x41))
        state = bridge.wait_for_type(StateReport, WAIT_S, bridge.cursor)
        frame = encode(state)
        assert frame.startswith(bytes.fromhex("24 53 17 41 00")) and frame in bridge.raw_bytes()
        assert (state.position.lat_e7, state.position.lon_e7, state.position.alt_mm) == (374106000, -60023000, 0)
        assert (state.status.flying, state.status.capacity) == (0, 1)
        # the geographic vector fills the 1-waypoint buffer: "flow control: buffer full"
        mark = bridge.cursor
        bridge.send_raw(bytes.fromhex("24 47 10 90 67 4C 16 28 1F 6C FC 10 27 00 00 00 00 00 00 6A"))
        bridge.wait_for(lambda m: m == FlowControl(False), WAIT_S, mark)
        assert bytes.fromhex("24 46 01 00 B9") in bridge.raw_bytes()
        # the cartesian vector now finds the buffer full: error 7
        mark = bridge.cursor
        bridge.send_raw(bytes.fromhex("24 58 10 00 00 A0 40 00 00 20 C0 00 00 40 40 00 00 C0 3F 59"))
        assert bridge.wait_for_type(ErrorReport, WAIT_S, mark) == ErrorReport(7, 0)
        # error 1 (checksum), detail 0: the spec's error vector
        mark = bridge.cursor
        bridge.send_raw(bytes.fromhex("24 43 01 10 AB"))
        assert bridge.wait_for_type(ErrorReport, WAIT_S, mark) == ErrorReport(1, 0)
        assert bytes.fromhex("24 45 04 01 00 00 00 B6") in bridge.raw_bytes()
        assert r.on_sim(lambda v: (v.queued, v.waypoint_speed_mm_s, v.hover)) == (1, 1500, False)
        # PV_WRITE16 port 10121 value 1: take off
        mark = bridge.cursor
        bridge.send_raw(bytes.fromhex("24 43 05 01 89 27 01 00 06"))
        assert bridge.wait_for_type(WritePort16Ack, WAIT_S, mark) == WritePort16Ack(10121, 1)


def test_dsp_to_pc_vectors_decode_at_the_bridge_over_a_pty():
    vectors = {
        "24 41 05 01 10 27 7F 00 03": WritePort16Ack(10000, 0x7F),
        "24 41 07 03 87 27 DC 05 00 00 26": ReadPortAck(10119, 1500),
        "24 46 01 00 B9": FlowControl(False),
        "24 45 04 01 00 00 00 B6": ErrorReport(1, 0),
    }
    state_hex = "24 53 17 41 00 D2 04 00 00 90 67 4C 16 28 1F 6C FC D0 07 00 00 01 00 00 03 10 8C"
    with PtyPort() as dsp, BridgeClient.open(dsp.path) as bridge:
        dsp.write(b"".join(bytes.fromhex(h) for h in vectors) + bytes.fromhex(state_hex))
        state = bridge.wait_for_type(StateReport, WAIT_S, since=0)
        assert bridge.messages() == [*vectors.values(), state]
        assert state.mask == 0x41 and state.dsp_time_ms == 1234
        assert (state.position.lat_e7, state.position.lon_e7, state.position.alt_mm) == (374106000, -60023000, 2000)
        s = state.status
        assert (s.flying, s.waypoint_reached, s.hover, s.queued, s.capacity) == (1, 0, 0, 3, 16)


# --------------------------------------------------------------------------- a full flight, frames only


def test_full_flight_driven_only_by_frames():
    square = [(0.0, 4.0), (4.0, 4.0), (4.0, 0.0), (0.0, 0.0)]  # east, north (m), 3 m up
    with running(speedup=100, buffer_capacity=2) as r, r.bridge() as bridge:
        assert bridge.request(WritePort16(10000, 0x7F)) == WritePort16Ack(10000, 0x7F)
        assert bridge.request(StateTxOn()) == StateTxOnAck()
        # 0.6 m/s: a 4 m leg lasts ~7 s of DSP time (67 ms wall), room for a loaded machine's Bridge
        assert bridge.request(WritePort32(10119, 600)) == WritePort32Ack(10119, 600)
        assert bridge.request(ReadPort(10119)) == ReadPortAck(10119, 600)
        assert bridge.request(WritePort16(10121, 1)) == WritePort16Ack(10121, 1)
        wait_status(bridge, lambda s: s.flying == 1, "flying")
        sent = [CartesianWaypoint(e, n, 3.0, 0.0) for e, n in square]
        assert bridge.send_waypoints(sent[:3], timeout=WAIT_S) == 3  # capacity 2: flow control makes it wait
        assert FlowControl(False) in bridge.messages(FlowControl)
        # The last one as soon as there is room (the second leg has begun), with a HOVER right behind
        # it: the vehicle stops on the second leg and keeps its waypoints.
        bridge.wait_may_send(WAIT_S)
        mark = bridge.cursor
        bridge.send_raw(encode(sent[3]) + encode(Hover()))
        assert bridge.wait_for_type(HoverAck, WAIT_S, mark) == HoverAck()
        assert not bridge.messages(ErrorReport, since=mark)
        still = bridge.wait_for_state(
            lambda s: s.status.hover == 1 and math.hypot(s.velocity.v_north_mm_s, s.velocity.v_east_mm_s) < 100,
            WAIT_S, what="holding still")
        assert (still.status.queued, still.status.waypoint_reached) == (2, 0)
        assert len(r.probe.of(WaypointStarted)) == 2  # none taken from the buffer while hovering
        assert bridge.request(Resume()) == ResumeAck()
        wait_status(bridge, lambda s: s.waypoint_reached == 1 and s.hover == 0, "the square completed")
        r.probe.wait_until(lambda: len(r.probe.of(WaypointReached)) >= 4)
        flown = [(e.waypoint.x_mm, e.waypoint.y_mm) for e in r.probe.of(WaypointReached)]
        assert flown == [pytest.approx((n * 1e3, -e * 1e3)) for e, n in square]
        # two more, slowly (the first leg lasts ~27 s of DSP time: no race with a loaded machine),
        # hold them with a HOVER, then clear: the active one and the queued one
        mark = bridge.cursor
        assert bridge.request(WritePort32(10119, 300)) == WritePort32Ack(10119, 300)
        for wp in (CartesianWaypoint(0.0, 8.0, 3.0, 0.0), CartesianWaypoint(0.0, 12.0, 3.0, 0.0)):
            assert bridge.send_waypoint(wp, WAIT_S) is None
        wait_status(bridge, lambda s: s.queued == 1, "one active, one queued", WAIT_S)
        assert bridge.request(Hover()) == HoverAck()
        assert r.on_sim(lambda v: (v.active is not None, v.queued)) == (True, 1)
        assert bridge.request(ClearWaypoints()) == ClearWaypointsAck(2)
        assert bridge.request(WritePort16(10122, 1)) == WritePort16Ack(10122, 1)
        wait_status(bridge, lambda s: s.flying == 0, "landed")
        landed = r.on_sim(lambda v: (v.phase.value, v.queued, v.active))
        assert landed == ("landed", 0, None)
        assert not [m for m in bridge.messages(ErrorReport, since=0)], "no refusal in a clean flight"
        # the positions in the state messages are the vehicle's estimate, at the same DSP time
        states = bridge.messages(StateReport)
        assert len(states) > 200
        r.probe.wait_until(lambda: states[-1].dsp_time_ms in r.probe.positions)
        with r.probe.lock:
            positions = dict(r.probe.positions)
        for s in states:
            x, y, z = positions[s.dsp_time_ms]
            lat, lon = HOME.to_geographic(x, y)
            assert abs(s.position.lat_e7 - lat * 1e7) <= 0.5 and abs(s.position.lon_e7 - lon * 1e7) <= 0.5
            assert abs(s.position.alt_mm - z) <= 0.5
        times = [s.dsp_time_ms for s in states]
        assert times == sorted(times) and len(set(times)) == len(times)
        assert bridge.messages(ClearWaypointsAck, since=mark) == [ClearWaypointsAck(2)]


# --------------------------------------------------------------------------- flow control


def test_flow_control_full_refused_room_and_repeated_every_second():
    with running(speedup=100, buffer_capacity=4) as r, r.bridge() as bridge:
        assert bridge.request(WritePort16(10000, 0x40)) == WritePort16Ack(10000, 0x40)
        assert bridge.request(StateTxOn()) == StateTxOnAck()
        # blast 7 waypoints at once on the ground, ignoring flow control
        sent = [CartesianWaypoint(0.0, 1.0 + k, 3.0, 0.0) for k in range(7)]
        mark = bridge.cursor
        bridge.send_raw(b"".join(encode(w) for w in sent))
        ack = bridge.ping()
        answers = acks_and_errors(bridge, mark)
        assert answers == [ErrorReport(7, 0)] * 3 + [ack]
        before_ack = [m for m in bridge.messages(since=mark)[:bridge.messages(since=mark).index(ack)]
                      if isinstance(m, FlowControl)]
        assert before_ack[-1] == FlowControl(False)  # (a repeat of 1 may come before the waypoints)
        assert r.on_sim(lambda v: [w.x_mm for w in v.buffer]) == [1000.0 * (1 + k) for k in range(4)]
        # while nothing changes, flow control is repeated every simulated second
        wait_status(bridge, lambda s: s.queued == 4, "4 queued")
        mark = bridge.cursor
        first = bridge.wait_for_type(StateReport, WAIT_S, mark)  # 3.5 s from here hold three whole seconds
        bridge.wait_for(lambda m: isinstance(m, StateReport) and m.dsp_time_ms >= first.dsp_time_ms + 3500, WAIT_S, mark)
        received = bridge.received(mark)
        repeat_times = []
        for a, b in zip(received, received[1:]):
            if isinstance(a.message, FlowControl):
                assert a.message == FlowControl(False)
                assert isinstance(b.message, StateReport)  # sent right before that step's state
                repeat_times.append(b.message.dsp_time_ms)
        assert len(repeat_times) >= 3
        assert all(t % 1000 == 0 for t in repeat_times)
        assert np.all(np.diff(repeat_times) == 1000)
        # take off: the first waypoint is taken, there is room again
        mark = bridge.cursor
        assert bridge.request(WritePort16(10121, 1)) == WritePort16Ack(10121, 1)
        bridge.wait_for(lambda m: m == FlowControl(True), WAIT_S, mark)
        # the refused ones were never queued; the accepted ones are flown in order, none lost
        assert bridge.send_waypoints(sent[4:], timeout=WAIT_S) == 3
        wait_status(bridge, lambda s: s.waypoint_reached == 1, "all reached", 20)
        r.probe.wait_until(lambda: len(r.probe.of(WaypointReached)) >= 7)
        accepted = [e.waypoint.x_mm for e in r.probe.of(WaypointAccepted)]
        reached = [e.waypoint.x_mm for e in r.probe.of(WaypointReached)]
        assert accepted == reached == [1000.0 * (1 + k) for k in range(7)]


def test_waypoints_sent_respecting_flow_control_are_never_lost_or_reordered():
    with running(speedup=200, buffer_capacity=3) as r, r.bridge() as bridge:
        assert bridge.request(WritePort16(10121, 1)) == WritePort16Ack(10121, 1)
        line = [CartesianWaypoint(0.0, 0.6 * k, 3.0, 0.0) for k in range(1, 16)]  # 0.6 m apart
        assert bridge.send_waypoints(line, timeout=WAIT_S) == len(line)
        assert not bridge.messages(ErrorReport)
        bridge.request(StateTxOn())
        wait_status(bridge, lambda s: s.waypoint_reached == 1, "the line flown", 20)
        r.probe.wait_until(lambda: len(r.probe.of(WaypointReached)) >= 15)
        started = [e.waypoint.x_mm for e in r.probe.of(WaypointStarted)]
        assert started == pytest.approx([600.0 * k for k in range(1, 16)])
        assert [e.seq for e in r.probe.of(WaypointReached)] == list(range(15))


# --------------------------------------------------------------------------- every error code on purpose


def test_each_error_code_1_to_10_provoked_and_answered():
    with running(speedup=100, buffer_capacity=1) as r, r.bridge() as bridge:
        def provoke(data, code, detail):
            mark = bridge.cursor
            bridge.send_raw(data)
            error = bridge.wait_for_type(ErrorReport, WAIT_S, mark)
            assert error == ErrorReport(code, detail), data.hex(" ")
            ack = bridge.ping()  # and nothing else came for that frame: no ack, no second error
            assert acks_and_errors(bridge, mark) == [error, ack]

        provoke(bytes.fromhex("24 43 05 01 10 27 7F 00 02"), 1, 0)                  # checksum
        provoke(encode_frame(ord("Q"), b"\x01\x02"), 2, ord("Q"))                    # unknown frame type
        provoke(encode_frame(ord("C"), bytes([0x10, 0])), 3, 0x10)                  # STATE_TX_ON with a byte
        provoke(encode_frame(ord("X"), bytes(15)), 3, ord("X"))                     # waypoint of 15 bytes
        provoke(encode_frame(ord("C"), b"\x42"), 4, 0x42)                           # unknown command
        provoke(encode(ReadPort(10120)), 5, 10120)                                  # unknown port
        provoke(encode(WritePort16(10000, 0x1FF)), 6, 10000)                        # mask bits unknown
        assert bridge.request(ReadPort(10000)) == ReadPortAck(10000, 0x7F)         # mask unchanged
        provoke(encode(WritePort32(10119, 0)), 6, 10119)                            # speed 0
        provoke(encode(WritePort16(10122, 1)), 9, 10122)                            # land on the ground
        provoke(encode(GeoWaypoint(374106000, -60023000, 3000, math.nan)), 10, 0)   # NaN heading
        provoke(encode(GeoWaypoint(-900_000_001, 0, 3000, 0.0)), 10, 0)             # latitude out of range
        assert bridge.send_waypoint(GeoWaypoint(374106000, -60023000, 3000, 0.0)) is None
        provoke(encode(GeoWaypoint(374106100, -60023000, 3000, 0.0)), 7, 0)         # buffer full
        assert r.on_sim(lambda v: v.queued) == 1
        assert bridge.request(WritePort16(10121, 1)) == WritePort16Ack(10121, 1)
        bridge.request(StateTxOn())
        wait_status(bridge, lambda s: s.flying == 1, "flying")
        provoke(encode(WritePort16(10121, 1)), 8, 10121)                            # take-off while flying
        assert r.transport.session.stats.refusals + r.transport.session.stats.frame_errors == 13


def test_after_a_crash_the_bridge_takes_each_error_24_as_its_command_s_refusal():
    with running() as r, r.bridge() as bridge:
        r.on_sim(lambda v: v.collide(2, 3000.0))  # struck by another vehicle of a fleet: crashed
        assert bridge.request(WritePort16(10121, 1), timeout=WAIT_S) == ErrorReport(24, 10121)
        assert bridge.request(Hover(), timeout=WAIT_S) == ErrorReport(24, 0x20)
        assert bridge.send_waypoint(CartesianWaypoint(0.0, 5.0, 3.0, 0.0), WAIT_S) == ErrorReport(24, ord("X"))
        assert bridge.send_waypoint(GeoWaypoint(374106000, -60023000, 3000, 0.0), WAIT_S) == ErrorReport(24, ord("G"))
        assert isinstance(bridge.ping(timeout=WAIT_S), PingAck)  # PING is still answered


# --------------------------------------------------------------------------- bad input


def test_one_megabyte_of_random_bytes_then_a_ping_gets_its_ack():
    noise = np.random.default_rng(1).integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    with running(speedup=20) as r, r.bridge() as bridge:
        mark = bridge.cursor
        bridge.send_raw(noise + BOGUS)  # and whatever frame the noise left open: no flush after it
        bridge.send_raw(encode(Ping(0xDEADBEEF)))
        ack = bridge.wait_for(lambda m: isinstance(m, PingAck), WAIT_S, mark).message
        assert ack.token == 0xDEADBEEF
        errors = bridge.messages(ErrorReport, since=mark)
        assert {e.code for e in errors} <= {1, 2, 3, 4, 6}
        assert ErrorReport(3, ord("C")) in errors  # the bogus opening, abandoned by the timeout
        # every framing error answered, each once
        assert len(errors) == r.on_sim(lambda v: r.transport.session.stats.frame_errors)
        assert r.transport.stats.frames_timed_out >= 1
        assert isinstance(bridge.ping(7), PingAck) and r.transport.stats.bytes_in >= len(noise) + 12


def test_a_bogus_opening_does_not_hold_a_quiet_bridges_command_back():
    # The bug as a Bridge saw it: noise ending in '$' 'C' 0xFF, then a quiet Bridge's
    # take-off -- which waited for 256 more bytes, long after the Bridge gave up.
    with running(speedup=20) as r, r.bridge() as bridge:
        bridge.send_raw(BOGUS)
        mark = bridge.cursor
        answer = bridge.request(WritePort16(10121, 1), timeout=WAIT_S)
        assert answer == WritePort16Ack(10121, 1)  # the ack, not the timeout's error 3 'C'
        assert bridge.messages(ErrorReport, since=mark) == [ErrorReport(3, ord("C"))]
        assert r.on_sim(lambda v: v.phase.value) == "taking_off"
        assert isinstance(bridge.ping(), PingAck)  # nothing held any more
        assert r.transport.stats.frames_timed_out == 1


def test_after_a_fuzz_burst_of_random_and_structured_frames_a_mission_flies():
    """Noise and frames of every kind (broken, truncated, unknown, harmless valid ones), then a mission."""
    rng = np.random.default_rng(11)
    pieces = []
    for k in range(3000):
        kind = k % 6
        if kind == 0:
            pieces.append(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes())
        elif kind == 1:  # a frame of a random type and payload, checksum right
            pieces.append(encode_frame(int(rng.choice(list(b"CGXAFESZ$"))), rng.bytes(int(rng.integers(0, 40)))))
        elif kind == 2:  # truncated
            frame = encode(GeoWaypoint(374106000, -60023000, 3000, 0.0))
            pieces.append(frame[: int(rng.integers(1, len(frame)))])
        elif kind == 3:  # broken checksum
            frame = bytearray(encode(Ping(int(rng.integers(0, 2**32)))))
            frame[-1] ^= 0x5A
            pieces.append(bytes(frame))
        elif kind == 4:  # harmless valid commands
            pieces.append(encode(ReadPort(10119)) + encode(Ping(int(rng.integers(0, 2**32)))))
        else:  # a bogus opening
            pieces.append(bytes([0x24, int(rng.choice(list(b"CGX"))), int(rng.integers(0, 256))]))
    burst = b"".join(pieces) + BOGUS
    with running(speedup=100, buffer_capacity=4) as r, r.bridge() as bridge:
        bridge.send_raw(burst)
        assert isinstance(bridge.ping(0xF00D, timeout=WAIT_S), PingAck)  # answered, and nothing held
        assert r.transport.stats.bytes_in >= len(burst)
        assert r.on_sim(lambda v: (v.phase.value, v.queued)) == ("landed", 0)  # the fuzz flew nothing
        bridge.request(WritePort16(10000, 0x40))
        bridge.request(StateTxOn())
        assert bridge.request(WritePort16(10121, 1)) == WritePort16Ack(10121, 1)
        wait_status(bridge, lambda s: s.flying == 1, "flying")
        assert bridge.send_waypoints([CartesianWaypoint(2.0, 2.0, 3.0, 0.0), CartesianWaypoint(0.0, 0.0, 3.0, 0.0)],
                                     timeout=WAIT_S) == 2
        wait_status(bridge, lambda s: s.waypoint_reached == 1 and s.queued == 0, "the mission flown", 20)
        r.probe.wait_until(lambda: len(r.probe.of(WaypointReached)) >= 2)
        assert bridge.request(WritePort16(10122, 1)) == WritePort16Ack(10122, 1)
        wait_status(bridge, lambda s: s.flying == 0, "landed")
        assert r.transport.stats.receiver_failures == 0


@pytest.fixture(scope="module")
def shared():
    with running(speedup=20) as r, r.bridge() as bridge:
        yield r, bridge


_frame_letters = st.sampled_from([0x24, *b"CGXAFESZ", 0x00, 0x01, 0x10, 0x30, 0xFF])
_structured = st.one_of(
    st.binary(max_size=600),                                               # random bytes
    st.builds(lambda t, n: bytes([0x24, t, n]), _frame_letters, st.integers(0, 255)),  # an opening
    st.builds(encode_frame, _frame_letters, st.binary(max_size=40)),         # frames of any type
    st.builds(lambda t, p: encode_frame(t, p)[:-1], _frame_letters, st.binary(max_size=40)),  # truncated
)


def _decoded_by_the_spec(data: bytes) -> list:
    """What a receiver that follows dsp-protocol.md (the codec, its normative vectors tested
    apart) makes of ``data`` written back to back and then a quiet line."""
    receiver = Receiver(Direction.PC_TO_DSP)
    return receiver.feed(data, 0.0) + receiver.poll(1.0)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(garbage=st.lists(_structured, max_size=6).map(b"".join), token=st.integers(0, 2**32 - 1))
def test_garbage_never_kills_the_receiver_and_a_frame_after_it_is_decoded(shared, garbage, token):
    sent = garbage + encode(Ping(token))  # no flush: the inter-byte timeout lets it out
    # (1 in about 256 of the garbage's open frames is completed by the ping's own bytes with a
    # valid checksum, and so swallows it, as the spec says: the test after this one)
    assume(Ping(token) in _decoded_by_the_spec(sent))
    r, bridge = shared
    mark = bridge.cursor
    bridge.send_raw(sent)
    ack = bridge.wait_for(lambda m: isinstance(m, PingAck) and m.token == token, WAIT_S, mark)
    assert ack is not None and r.thread.is_alive()


def test_a_frame_that_garbage_completes_with_a_valid_checksum_is_that_frame_and_the_next_is_heard(shared):
    """The case the fuzz found: ``24 10 0A`` opens a 10-byte frame of the unknown type 0x10; the
    PING after it gives the payload's last two bytes and the checksum, which is valid. So the
    DSP reports that frame (error 2, detail 0x10), skips the PING's rest (no STX in it) and,
    hunting again, answers the next PING."""
    r, bridge = shared
    sent = b"$\x10\n$$\x00$C\x02\x84E" + encode(Ping(0))
    assert _decoded_by_the_spec(sent) == [FrameError(ErrorCode.UNKNOWN_FRAME_TYPE, 0x10, False)]
    mark = bridge.cursor
    bridge.send_raw(sent)
    assert bridge.wait_for_type(ErrorReport, WAIT_S, mark) == ErrorReport(2, 0x10)
    assert isinstance(bridge.ping(0xBEEF, timeout=WAIT_S), PingAck)
    assert not [m for m in bridge.messages(PingAck, mark) if m.token == 0]  # the swallowed PING: unanswered


@pytest.mark.timing
def test_after_noise_the_next_command_is_answered_within_100_ms(shared):
    """The spec's bound, measured: write of the command's last byte -> its ack decoded here.

    The ack comes after the command ran, so this bounds when it ran too. Each
    burst ends in a bogus opening that swallows the command; only the 50 ms
    timeout releases it. Wide margin for a loaded machine: the median must be
    within 100 ms, every one within 300 ms (without the timeout: never).
    """
    r, bridge = shared
    rng = np.random.default_rng(7)
    latencies = []
    for k in range(15):
        noise = rng.integers(0, 256, int(rng.integers(1, 4096)), dtype=np.uint8).tobytes()
        bridge.send_raw(noise + BOGUS)
        token = 0x5000 + k
        mark = bridge.cursor
        sent = time.monotonic()
        bridge.send(Ping(token))
        ack = bridge.wait_for(lambda m: isinstance(m, PingAck) and m.token == token, WAIT_S, mark)
        latencies.append(ack.wall - sent)
    assert np.median(latencies) < 0.100, latencies
    assert max(latencies) < 0.300, latencies
    assert min(latencies) >= 0.045, latencies  # it was held: the timeout, not luck, let it go


# --------------------------------------------------------------------------- the waypoint-speed port


def test_waypoint_speed_port_applies_to_the_waypoint_flown_now():
    with running(speedup=100) as r, r.bridge() as bridge:
        bridge.request(WritePort16(10000, 0x43))  # position, velocity, status
        bridge.request(StateTxOn())
        bridge.request(WritePort32(10119, 600))
        bridge.send_waypoint(CartesianWaypoint(0.0, 60.0, 3.0, 0.0))  # arrives while 600 is in force
        bridge.request(WritePort16(10121, 1))
        wait_status(bridge, lambda s: s.flying == 1, "flying")

        def cruising(speed):
            # ten consecutive states at the speed (5 % tolerance)
            run = []
            def pred(s):
                ok = abs(math.hypot(s.velocity.v_north_mm_s, s.velocity.v_east_mm_s) - speed) < 0.05 * speed
                run.append(ok)
                return len(run) >= 10 and all(run[-10:])
            bridge.wait_for_state(pred, WAIT_S, what=f"cruise at {speed} mm/s")

        cruising(600)
        assert bridge.request(WritePort32(10119, 1800)) == WritePort32Ack(10119, 1800)
        cruising(1800)
        assert len(r.probe.of(WaypointStarted)) == 1 and not r.probe.of(WaypointReached)


# --------------------------------------------------------------------------- robustness of the link


def test_closing_and_reopening_the_bridge_end_does_not_kill_the_simulator():
    with running(speedup=50, stall_s=0.1) as r:  # give up on the absent reader sooner: no need to wait 0.5 s
        with r.bridge() as bridge:
            bridge.request(StateTxOn())
            assert isinstance(bridge.ping(), PingAck)
        steps = r.on_sim(lambda v: v.steps)
        # nobody reads while the state stream runs: the pty fills, the output is discarded, steps go on
        r.probe.wait_until(lambda: r.transport.stats.bytes_discarded > 0, what="the unread output discarded")
        assert r.on_sim(lambda v: v.steps) > steps
        for _ in range(3):
            with r.bridge() as bridge:
                ack = bridge.ping()
                assert isinstance(ack, PingAck)
                assert isinstance(bridge.wait_for_type(StateReport, WAIT_S), StateReport)
        assert r.thread.is_alive()


def test_a_serial_device_path_is_opened_with_pyserial():
    with PtyPort() as line:  # stands in for a USB serial adapter: the simulator opens its path
        with running(speedup=50, port=line.path) as r:
            assert r.transport.path == line.path
            with BridgeClient(line) as bridge:
                assert bridge.wait_for_type(FlowControl, WAIT_S, since=0) == FlowControl(True)  # start-up
                assert bridge.request(WritePort16(10000, 0x41)) == WritePort16Ack(10000, 0x41)
                ack = bridge.ping(99)
                assert isinstance(ack, PingAck) and ack.token == 99


def test_a_serial_device_that_goes_away_does_not_kill_the_simulator(caplog):
    line = PtyPort()
    with running(speedup=50, port=line.path) as r:
        with BridgeClient(line) as bridge:
            assert isinstance(bridge.ping(), PingAck)
        # BridgeClient.close closed the line: the device is gone (like an unplugged USB adapter)
        r.probe.wait_until(lambda: any("failed" in rec.getMessage() for rec in caplog.records
                                       if rec.name == "sitl.dsp"), what="the failure noticed")
        steps = r.on_sim(lambda v: v.steps)
        r.probe.wait_until(lambda: r.vehicle.steps > steps + 20, what="steps going on")
        assert r.transport.path == line.path


def test_a_receiver_exception_is_logged_counted_and_the_link_keeps_listening(monkeypatch, caplog):
    import protocol.dsp.transport as transport_module

    poison = b"\xde\xad\xfa\x11"

    class Flawed(Receiver):  # the real receiver, with a bug that one byte sequence triggers
        recent = b""  # the last bytes fed, whatever the reads' split

        def feed(self, data, now_s=None):
            self.recent = (self.recent + data)[-len(poison):]
            if self.recent == poison:
                raise RuntimeError("a decoding bug")
            return super().feed(data, now_s)

    monkeypatch.setattr(transport_module, "Receiver", Flawed)
    with running(speedup=20) as r, r.bridge() as bridge:
        for k in range(3):
            bridge.send_raw(poison)
            r.probe.wait_until(lambda: r.transport.stats.receiver_failures == k + 1, what="the failure counted")
            assert isinstance(bridge.ping(), PingAck)  # the reader lives on: not deaf
        failures = [rec for rec in caplog.records if rec.name == "sitl.dsp" and "receiver failed" in rec.getMessage()]
        assert len(failures) == 1 and failures[0].exc_info is not None  # once, with the traceback


def test_a_serial_device_outage_is_reported_when_it_starts_and_when_it_ends(tmp_path, caplog):
    """A USB adapter unplugged, then plugged back: a symlink stands for its stable path."""
    device = tmp_path / "ttyUSB0"
    line = PtyPort()
    device.symlink_to(line.path)
    caplog.set_level(logging.INFO, logger="sitl.dsp")
    transport_log = lambda: [rec for rec in caplog.records if rec.name == "sitl.dsp"  # noqa: E731
                             and rec.getMessage().startswith(f"serial port {device}")]
    config = Config()
    transport = DspTransport(str(device), announce=None, reopen_interval_s=0.02)
    probe = Probe()
    sim = Simulation(make_vehicle(config=config), make_clock(config.period_s, 50), [transport, probe])
    thread = threading.Thread(target=sim.run, daemon=True)
    transport.open()
    thread.start()
    try:
        with BridgeClient(line) as bridge:
            assert isinstance(bridge.ping(), PingAck)
        device.unlink()  # unplugged: the line closed and the path gone
        probe.wait_until(lambda: transport.stats.reopen_attempts >= 10, what="ten reopen attempts")
        down = transport_log()
        assert len(down) == 1 and down[0].levelno == 30, [rec.getMessage() for rec in down]
        assert "failed" in down[0].getMessage() and "no such device" in down[0].getMessage()
        assert transport.outage.failing and transport.stats.port_outages == 1
        line = PtyPort()  # plugged back in
        device.symlink_to(line.path)
        probe.wait_until(lambda: not transport.outage.failing, what="the device reopened")
        with BridgeClient(line) as bridge:  # (closing it unplugs the device again: check before that)
            assert isinstance(bridge.ping(), PingAck)
            lines = [rec.getMessage() for rec in transport_log()]
            assert len(lines) == 2 and "reopened after" in lines[1], lines
    finally:
        sim.stop()
        thread.join(WAIT_S)
        line.close()
    assert not thread.is_alive()


def test_a_path_that_cannot_be_opened_is_a_user_error():
    from sitl.runtime.participant import UserError

    with pytest.raises(UserError, match="cannot open serial port '/dev/no-such-tty'"):
        DspTransport("/dev/no-such-tty").open()


def test_the_state_stream_has_one_frame_per_control_period_of_dsp_time():
    with running(speedup=100) as r, r.bridge() as bridge:
        bridge.request(StateTxOn())
        first = bridge.ping()
        mark = bridge.cursor
        bridge.wait_for_state(lambda s: s.dsp_time_ms >= first.dsp_time_ms + 10_000, WAIT_S, mark)
        states = bridge.messages(StateReport, since=mark)
        assert [s.dsp_time_ms for s in states] == list(range(states[0].dsp_time_ms, states[-1].dsp_time_ms + 1, 50))


@pytest.mark.timing
def test_speedup_drives_dsp_time_and_the_state_stream():
    with running(speedup=20) as r, r.bridge() as bridge:
        bridge.request(StateTxOn())
        first = bridge.ping()
        t0 = time.monotonic()
        mark = bridge.cursor
        bridge.wait_for_state(lambda s: s.dsp_time_ms >= first.dsp_time_ms + 5_000, WAIT_S, mark)  # ~0.25 s wall
        wall = time.monotonic() - t0
        assert 0.15 < wall < 1.0  # 5 simulated seconds at x20 (wide: a loaded machine)


@pytest.mark.timing
def test_acks_do_not_wait_for_the_next_step_at_speedup_1():
    with running(speedup=1.0) as r, r.bridge() as bridge:
        bridge.ping()
        latencies = []
        for _ in range(20):
            t0 = time.perf_counter()
            assert isinstance(bridge.ping(), PingAck)
            latencies.append(time.perf_counter() - t0)
        assert np.median(latencies) < 0.010  # a 50 ms control period would make it ~25-50 ms


# --------------------------------------------------------------------------- the real sitl process


SITL = [sys.executable, "-m", "sitl"]


@contextmanager
def sitl(*args, stdin=subprocess.PIPE):
    proc = Process([*SITL, "--transport", "dsp", "--port", "pty", *args], stdin=stdin)
    try:
        line = proc.wait_line("out", r"^DSP pseudo-terminal: /dev/pts/\d+$")
        proc.path = line.split(": ", 1)[1]
        yield proc
    finally:
        proc.kill()


def test_sitl_prints_the_path_injects_errors_from_the_console_and_quits_cleanly():
    with sitl("--speedup", "20") as proc:
        for _ in range(2):  # a Bridge that closes and reopens the device
            with BridgeClient.open(proc.path) as bridge:
                assert isinstance(bridge.ping(), PingAck)
        bridge = BridgeClient.open(proc.path)
        assert isinstance(bridge.ping(), PingAck)
        mark = bridge.cursor
        proc.send("e 42\n")
        assert bridge.wait_for_type(ErrorReport, WAIT_S, mark) == ErrorReport(42, 0)
        proc.send("e 300 7\n")
        bridge.wait_for(lambda m: m == ErrorReport(300, 7), WAIT_S, mark)
        proc.send("e forty-two\n")
        usage = proc.wait_line("err", r"^console: ")
        assert "e CODE" in usage
        assert isinstance(bridge.ping(), PingAck)  # still running
        proc.send("q\n")
        assert proc.finish() == 0
        bridge.close()
        proc.wait_line("err", r"DSP link closed")
        assert not [line for line in proc.lines["err"] if line and "Traceback" in line]
        assert [line for line in proc.lines["out"] if line] == [f"DSP pseudo-terminal: {proc.path}"]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=lambda s: s.name)
def test_sitl_stops_cleanly_on_a_signal_and_keeps_running_with_stdin_at_eof(signum):
    with sitl("--speedup", "20", stdin=subprocess.DEVNULL) as proc, BridgeClient.open(proc.path) as bridge:
        proc.wait_line("err", r"console input ended")
        first = bridge.ping()
        bridge.wait_for(lambda m: isinstance(m, FlowControl), WAIT_S)  # a repeat: a simulated second later
        second = bridge.ping()
        assert second.dsp_time_ms > first.dsp_time_ms and proc.p.poll() is None
        proc.p.send_signal(signum)
        assert proc.finish() == 0
        proc.wait_line("err", rf"stopped \(signal {signum.name}\)")
        proc.wait_line("err", r"DSP link closed")
        assert not [line for line in proc.lines["err"] if line and "Traceback" in line]


def test_sitl_with_a_bad_port_exits_2_with_one_line():
    proc = Process([*SITL, "--transport", "dsp", "--port", "/dev/no-such-tty"], stdin=subprocess.DEVNULL)
    assert proc.finish() == 2
    err = [line for line in proc.lines["err"] if line]
    assert err == ["sitl: cannot open serial port '/dev/no-such-tty': no such device "
                   "(give a device path such as /dev/ttyUSB0, or 'pty' to create a pseudo-terminal)"]


def test_sitl_tools_bridge_scripted_against_sitl():
    with sitl("--speedup", "50") as proc:
        script = ("ping 5; mask 0x41; state on; speed 1500; read 10119; takeoff; wait flying; "
                  "geo 37.4106 -6.0023 3 0; wait reached; write16 10121 2; frame Z; hover; resume; clear; land; "
                  "wait landed; quit")
        tool = Process([sys.executable, "-m", "tools.cli", "bridge", "--port", proc.path, "--state-every", "0",
                        "--json", "-c", script], stdin=subprocess.DEVNULL)
        assert tool.finish(30) == 3, tool.lines  # 3: the DSP refused a command (write16 10121 2), the rest ran
        import json

        frames = [json.loads(line) for line in tool.lines["out"] if line]
        acks = [(f["command"], f.get("value", f.get("token"))) for f in frames if f["kind"] == "ack"]
        assert acks == [("PING", 5), ("PV_WRITE16", 0x41), ("STATE_TX_ON", None), ("PV_WRITE32", 1500),
                        ("PV_READ", 1500), ("PV_WRITE16", 1), ("HOVER", None), ("RESUME", None),
                        ("CLEAR_WAYPOINTS", None),
                        ("PV_WRITE16", 1)]
        errors = [(f["code"], f["detail"]) for f in frames if f["kind"] == "error"]
        assert errors == [(6, 10121), (2, ord("Z"))]
        assert any(f["kind"] == "flow" for f in frames)
        assert not any(f["kind"] == "state" for f in frames)
        assert any("queued" in line for line in tool.lines["err"] if line)


def test_sitl_tools_bridge_usage_errors():
    tool = Process([sys.executable, "-m", "tools.cli", "bridge", "--port", "/dev/no-such-tty", "-c", "ping"],
                   stdin=subprocess.DEVNULL)
    assert tool.finish() == 2
    assert [line for line in tool.lines["err"] if line][0].startswith("sitl-tools bridge: cannot open serial port")
    with PtyPort() as line:
        tool = Process([sys.executable, "-m", "tools.cli", "bridge", "--port", line.path, "-c", "ping; fly away"],
                       stdin=subprocess.DEVNULL)
        assert tool.finish() == 2
        assert "command 2 'fly away': unknown command 'fly'" in tool.lines["err"][0]
