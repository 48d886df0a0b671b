"""The sans-IO codec of the DSP serial protocol (``protocol.dsp``) against ``dsp-protocol.md``.

No port, no sleeps, no mocks: bytes in, events out. The spec's test vectors are
checked both ways; framing errors 1-4, the resynchronisation rule and bounded
buffering are provoked directly; hypothesis feeds arbitrary streams and compares
the bulk receiver with a literal byte-at-a-time reference state machine. The
inter-byte timeout is tested with injected times (``feed(data, now_s)``,
``poll(now_s)``): exactly, and against a timed byte-at-a-time reference.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.dsp import (
    ACK_CLASSES,
    COMMAND_CLASSES,
    DEFAULT_STATE_MASK,
    MAX_FRAME,
    NEED_DATA,
    STX,
    AngularRates,
    Attitude,
    CartesianWaypoint,
    ClearWaypoints,
    ClearWaypointsAck,
    Command,
    CommandCode,
    Direction,
    ErrorReport,
    FlowControl,
    FrameError,
    FrameType,
    GeoWaypoint,
    INTER_BYTE_TIMEOUT_S,
    Hover,
    HoverAck,
    Ping,
    PingAck,
    Position,
    ReadPort,
    ReadPortAck,
    Receiver,
    Resume,
    ResumeAck,
    Rotor,
    Servos,
    StateGroup,
    StateReport,
    StateTxOff,
    StateTxOffAck,
    StateTxOn,
    StateTxOnAck,
    Status,
    Health,
    Velocity,
    WritePort16,
    WritePort16Ack,
    WritePort32,
    WritePort32Ack,
    checksum,
    encode,
    encode_frame,
)
from sitl.core.errors import DspError, ErrorCode

PC = Direction.PC_TO_DSP
DSP = Direction.DSP_TO_PC
OTHER = {PC: DSP, DSP: PC}

# Zero bytes that complete any frame a '$' in preceding garbage may have opened:
# a frame's len byte is at most 2 bytes after its STX, so a frame opened in the
# garbage ends at most 255 + 1 bytes after the garbage (zeros announce len 0).
FLUSH = bytes(256)

# --------------------------------------------------------------------------- test vectors

VECTORS = [
    pytest.param(PC, WritePort16(10000, 0x007F), "24 43 05 01 10 27 7F 00 01", id="pc-write16-state-mask"),
    pytest.param(PC, WritePort32(10119, 1500), "24 43 07 02 87 27 DC 05 00 00 25", id="pc-write32-speed"),
    pytest.param(PC, WritePort16(10121, 1), "24 43 05 01 89 27 01 00 06", id="pc-write16-takeoff"),
    pytest.param(PC, ReadPort(10119), "24 43 03 03 87 27 09", id="pc-read-speed"),
    pytest.param(PC, StateTxOn(), "24 43 01 10 AC", id="pc-state-tx-on"),
    pytest.param(PC, Hover(), "24 43 01 20 9C", id="pc-hover"),
    pytest.param(PC, Ping(0xDEADBEEF), "24 43 05 30 EF BE AD DE 50", id="pc-ping"),
    pytest.param(
        PC,
        GeoWaypoint(lat_e7=374106000, lon_e7=-60023000, alt_mm=10000, heading_rad=0.0),
        "24 47 10 90 67 4C 16 28 1F 6C FC 10 27 00 00 00 00 00 00 6A",
        id="pc-geo-waypoint",
    ),
    pytest.param(
        PC,
        CartesianWaypoint(east_m=5.0, north_m=-2.5, up_m=3.0, heading_rad=1.5),
        "24 58 10 00 00 A0 40 00 00 20 C0 00 00 40 40 00 00 C0 3F 59",
        id="pc-cartesian-waypoint",
    ),
    pytest.param(DSP, WritePort16Ack(10000, 0x007F), "24 41 05 01 10 27 7F 00 03", id="dsp-ack-write16"),
    pytest.param(DSP, ReadPortAck(10119, 1500), "24 41 07 03 87 27 DC 05 00 00 26", id="dsp-ack-read"),
    pytest.param(DSP, FlowControl(may_send=False), "24 46 01 00 B9", id="dsp-flow-full"),
    pytest.param(DSP, ErrorReport(1, 0), "24 45 04 01 00 00 00 B6", id="dsp-error-checksum"),
    pytest.param(
        DSP,
        StateReport(
            mask=0x0041,
            dsp_time_ms=1234,
            position=Position(lat_e7=374106000, lon_e7=-60023000, alt_mm=2000),
            status=Status(flying=1, waypoint_reached=0, hover=0, queued=3, capacity=16),
        ),
        "24 53 17 41 00 D2 04 00 00 90 67 4C 16 28 1F 6C FC D0 07 00 00 01 00 00 03 10 8C",
        id="dsp-state-position-status",
    ),
]


@pytest.mark.parametrize(("direction", "message", "frame_hex"), VECTORS)
def test_vector_encodes_to_exactly_the_frame(direction, message, frame_hex):
    assert encode(message) == bytes.fromhex(frame_hex)


@pytest.mark.parametrize(("direction", "message", "frame_hex"), VECTORS)
def test_vector_decodes_to_exactly_the_message(direction, message, frame_hex):
    rx = Receiver(direction)
    rx.receive_data(bytes.fromhex(frame_hex))
    event = rx.next_event()
    assert event == message
    assert type(event) is type(message)
    assert rx.next_event() is NEED_DATA
    assert rx.pending_bytes == 0


@pytest.mark.parametrize(("direction", "message", "frame_hex"), VECTORS)
def test_vector_fed_one_byte_at_a_time(direction, message, frame_hex):
    rx = Receiver(direction)
    frame = bytes.fromhex(frame_hex)
    events = []
    for b in frame[:-1]:
        events += rx.feed(bytes([b]))
    assert events == []
    assert rx.pending_bytes == len(frame) - 1
    assert rx.feed(frame[-1:]) == [message]


@pytest.mark.parametrize(("direction", "message", "frame_hex"), VECTORS)
def test_vector_is_unknown_frame_type_the_other_way(direction, message, frame_hex):
    frame = bytes.fromhex(frame_hex)
    assert Receiver(OTHER[direction]).feed(frame) == [FrameError(ErrorCode.UNKNOWN_FRAME_TYPE, frame[1])]


@pytest.mark.parametrize(("direction", "message", "frame_hex"), VECTORS)
def test_vector_checksum_function(direction, message, frame_hex):
    frame = bytes.fromhex(frame_hex)
    assert checksum(frame[1], frame[3:-1]) == frame[-1]
    assert encode_frame(frame[1], frame[3:-1]) == frame


# --------------------------------------------------------------------------- round trips

ROUND_TRIP = [
    (PC, WritePort16(0, 0)),
    (PC, WritePort16(0xFFFF, 0xFFFF)),
    (PC, WritePort32(10119, -0x8000_0000)),
    (PC, WritePort32(10119, 0x7FFF_FFFF)),
    (PC, ReadPort(10122)),
    (PC, StateTxOn()),
    (PC, StateTxOff()),
    (PC, Hover()),
    (PC, Resume()),
    (PC, ClearWaypoints()),
    (PC, Ping(0)),
    (PC, Ping(0xFFFF_FFFF)),
    (PC, GeoWaypoint(-0x8000_0000, 0x7FFF_FFFF, -1, -3.140625)),
    (PC, CartesianWaypoint(-0.5, 0.25, 1e6, math.inf)),
    (DSP, WritePort16Ack(10121, 1)),
    (DSP, WritePort32Ack(10119, 1500)),
    (DSP, ReadPortAck(10000, 0x7F)),
    (DSP, ReadPortAck(10119, -1)),
    (DSP, StateTxOnAck()),
    (DSP, StateTxOffAck()),
    (DSP, HoverAck()),
    (DSP, ResumeAck()),
    (DSP, ClearWaypointsAck(cleared=7)),
    (DSP, PingAck(token=0xDEADBEEF, dsp_time_ms=0xFFFF_FFFF)),
    (DSP, FlowControl(True)),
    (DSP, FlowControl(False)),
    (DSP, ErrorReport(ErrorCode.LANDING_REFUSED, 10122)),
    (DSP, ErrorReport(300, 0xFFFF)),
    (DSP, StateReport(0, 0)),
    (
        DSP,
        StateReport.of(
            0xFFFF_FFFF,
            position=Position(-1, 2, 3),
            velocity=Velocity(-100, 200, -0x8000_0000),
            attitude=Attitude(0.5, -0.25, 3.0),
            rates=AngularRates(0.125, -8.0, 0.0),
            rotor=Rotor(0xFFFF),
            servos=Servos(-0x8000, 0x7FFF, 0, 1, -1),
            status=Status(0, 1, 1, 255, 255),
            health=Health(0xFFFF, 3),
        ),
    ),
] + [
    (DSP, StateReport.of(42, **{name: cls(*([1] * len(dataclasses.fields(cls))))}))
    for name, cls in [
        ("position", Position),
        ("velocity", Velocity),
        ("attitude", Attitude),
        ("rates", AngularRates),
        ("rotor", Rotor),
        ("servos", Servos),
        ("status", Status),
        ("health", Health),
    ]
]


@pytest.mark.parametrize(("direction", "message"), ROUND_TRIP, ids=lambda v: getattr(v, "value", None) or repr(v)[:60])
def test_round_trip(direction, message):
    frame = encode(message)
    assert frame[0] == STX
    assert frame[2] == len(frame) - 4
    assert sum(frame[1:]) % 256 == 0
    assert Receiver(direction).feed(frame) == [message]


def test_round_trip_covers_every_message_type():
    covered = {type(msg) for _, msg in ROUND_TRIP}
    expected = (
        set(COMMAND_CLASSES.values())
        | set(ACK_CLASSES.values())
        | {GeoWaypoint, CartesianWaypoint, FlowControl, ErrorReport, StateReport}
    )
    assert covered == expected


def test_every_ack_pairs_with_its_command():
    assert set(COMMAND_CLASSES) == set(ACK_CLASSES) == set(CommandCode)
    for code in CommandCode:
        assert COMMAND_CLASSES[code].code == ACK_CLASSES[code].code == code


def test_state_report_of_derives_the_mask():
    report = StateReport.of(5, rotor=Rotor(1200), status=Status(1, 0, 0, 0, 16))
    assert report.mask == StateGroup.ROTOR | StateGroup.STATUS
    assert report.position is None
    full = StateReport.of(
        0,
        position=Position(0, 0, 0),
        velocity=Velocity(0, 0, 0),
        attitude=Attitude(0, 0, 0),
        rates=AngularRates(0, 0, 0),
        rotor=Rotor(0),
        servos=Servos(0, 0, 0, 0, 0),
        status=Status(0, 0, 0, 0, 0),
    )
    assert full.mask == DEFAULT_STATE_MASK
    assert len(encode(full)) == 4 + 2 + 4 + 12 + 12 + 12 + 12 + 2 + 10 + 5


def test_non_finite_waypoint_is_encodable_so_error_10_can_be_tested():
    [event] = Receiver(PC).feed(encode(GeoWaypoint(0, 0, 0, math.nan)))
    assert isinstance(event, GeoWaypoint) and math.isnan(event.heading_rad)


def test_decoded_f32_is_the_binary32_value():
    [event] = Receiver(PC).feed(encode(CartesianWaypoint(0.1, 0.0, 0.0, 0.0)))
    assert event.east_m == float(np.float32(0.1))


# --------------------------------------------------------------------------- framing errors 1-4


def _frame(frame_type, payload=b""):
    return encode_frame(frame_type if isinstance(frame_type, int) else ord(frame_type), bytes(payload))


def _bad_checksum(frame: bytes) -> bytes:
    return frame[:-1] + bytes([(frame[-1] + 1) & 0xFF])


FRAME_ERRORS = [
    pytest.param(PC, _bad_checksum(encode(Hover())), ErrorCode.CHECKSUM, 0, id="1-checksum-command"),
    pytest.param(DSP, _bad_checksum(encode(FlowControl(True))), ErrorCode.CHECKSUM, 0, id="1-checksum-flow"),
    pytest.param(PC, _frame("Z"), ErrorCode.UNKNOWN_FRAME_TYPE, ord("Z"), id="2-type-Z"),
    pytest.param(PC, _frame(0x00, b"\x01\x02"), ErrorCode.UNKNOWN_FRAME_TYPE, 0, id="2-type-0x00"),
    pytest.param(PC, _frame("S", bytes(6)), ErrorCode.UNKNOWN_FRAME_TYPE, ord("S"), id="2-state-at-dsp"),
    pytest.param(DSP, _frame("C", b"\x20"), ErrorCode.UNKNOWN_FRAME_TYPE, ord("C"), id="2-command-at-pc"),
    pytest.param(PC, _frame("C"), ErrorCode.BAD_LENGTH, ord("C"), id="3-command-empty"),
    pytest.param(PC, _frame("C", b"\x01\x10\x27\x7f"), ErrorCode.BAD_LENGTH, 0x01, id="3-write16-short"),
    pytest.param(PC, _frame("C", b"\x02\x87\x27\xdc\x05\x00\x00\x00"), ErrorCode.BAD_LENGTH, 0x02, id="3-write32-long"),
    pytest.param(PC, _frame("C", b"\x20\x00"), ErrorCode.BAD_LENGTH, 0x20, id="3-hover-with-parameter"),
    pytest.param(PC, _frame("C", b"\x30\xef\xbe\xad"), ErrorCode.BAD_LENGTH, 0x30, id="3-ping-short"),
    pytest.param(PC, _frame("G", bytes(15)), ErrorCode.BAD_LENGTH, ord("G"), id="3-geo-short"),
    pytest.param(PC, _frame("X", bytes(17)), ErrorCode.BAD_LENGTH, ord("X"), id="3-cartesian-long"),
    pytest.param(DSP, _frame("A"), ErrorCode.BAD_LENGTH, ord("A"), id="3-ack-empty"),
    pytest.param(DSP, _frame("A", b"\x30" + bytes(4)), ErrorCode.BAD_LENGTH, 0x30, id="3-ping-ack-short"),
    pytest.param(DSP, _frame("A", b"\x10\x00"), ErrorCode.BAD_LENGTH, 0x10, id="3-state-on-ack-long"),
    pytest.param(DSP, _frame("F"), ErrorCode.BAD_LENGTH, ord("F"), id="3-flow-empty"),
    pytest.param(DSP, _frame("E", bytes(3)), ErrorCode.BAD_LENGTH, ord("E"), id="3-error-short"),
    pytest.param(DSP, _frame("S", b"\x41"), ErrorCode.BAD_LENGTH, ord("S"), id="3-state-no-mask"),
    pytest.param(DSP, _frame("S", b"\x41\x00" + bytes(4 + 12)), ErrorCode.BAD_LENGTH, ord("S"), id="3-state-short-for-mask"),
    pytest.param(DSP, _frame("S", b"\x00\x00" + bytes(5)), ErrorCode.BAD_LENGTH, ord("S"), id="3-state-long-for-mask"),
    pytest.param(DSP, _frame("S", b"\x80\x00" + bytes(4)), ErrorCode.BAD_LENGTH, ord("S"), id="3-state-unknown-mask-bit"),
    pytest.param(PC, _frame("C", b"\x99"), ErrorCode.UNKNOWN_COMMAND, 0x99, id="4-command-0x99"),
    pytest.param(PC, _frame("C", b"\x00\x01\x02"), ErrorCode.UNKNOWN_COMMAND, 0x00, id="4-command-0x00"),
    pytest.param(DSP, _frame("A", b"\x42"), ErrorCode.UNKNOWN_COMMAND, 0x42, id="4-ack-of-0x42"),
    pytest.param(DSP, _frame("F", b"\x02"), ErrorCode.VALUE_OUT_OF_RANGE, ord("F"), id="6-flow-flag-2"),
]


@pytest.mark.parametrize(("direction", "frame", "code", "detail"), FRAME_ERRORS)
def test_framing_error_reported_with_detail(direction, frame, code, detail):
    rx = Receiver(direction)
    [event] = rx.feed(frame)
    assert event == FrameError(code, detail)
    assert event.code is code
    assert rx.pending_bytes == 0
    # The next good frame is decoded as usual.
    good = encode(Hover() if direction is PC else HoverAck())
    assert rx.feed(good) == [Hover() if direction is PC else HoverAck()]


def test_frame_error_becomes_the_error_frame_of_the_spec():
    [event] = Receiver(PC).feed(_bad_checksum(encode(Hover())))
    assert encode(event.to_error_report()) == bytes.fromhex("24 45 04 01 00 00 00 B6")
    assert event.to_dsp_error() == DspError(1, 0)
    assert event.reason == "checksum mismatch"


# --------------------------------------------------------------------------- resynchronisation


def test_good_frame_after_a_frame_with_a_wrong_checksum():
    stream = _bad_checksum(encode(Ping(1))) + encode(Ping(2))
    assert Receiver(PC).feed(stream) == [FrameError(ErrorCode.CHECKSUM, 0), Ping(2)]


def test_good_frame_inside_a_broken_frames_payload_is_found():
    inner = encode(Ping(0xDEADBEEF))  # 9 bytes
    payload = inner + bytes(16 - len(inner))
    outer = bytes([STX, ord("G"), 16]) + payload + bytes([0x00])
    assert sum(outer[1:]) % 256 != 0  # the outer frame is broken
    assert Receiver(PC).feed(outer) == [FrameError(ErrorCode.CHECKSUM, 0), Ping(0xDEADBEEF)]


def test_stray_stx_right_before_a_frame():
    # The stray '$' opens a frame whose type is '$' and len 0x43: it swallows the
    # good frame, so nothing comes out until that frame is complete...
    rx = Receiver(PC)
    assert rx.feed(b"$" + encode(StateTxOn())) == []
    # ...then it fails its checksum and hunting restarts right after the stray '$'.
    assert rx.feed(FLUSH) == [FrameError(ErrorCode.CHECKSUM, 0), StateTxOn()]
    assert rx.pending_bytes == 0


def test_truncated_frame_followed_by_a_good_one():
    truncated = encode(WritePort16(10000, 0x7F))[:4]  # len 5 will take 1 + 5 bytes of what follows
    good = encode(Ping(7))
    stream = truncated + good + FLUSH
    assert Receiver(PC).feed(stream) == [FrameError(ErrorCode.CHECKSUM, 0), Ping(7)]


def test_frame_with_valid_checksum_is_consumed_whole_even_if_refused():
    # A frame of an unknown type is judged once, as a whole: a frame-shaped
    # sequence inside its payload is not re-read.
    inner = encode(Hover())
    assert Receiver(PC).feed(_frame("Z", inner)) == [FrameError(ErrorCode.UNKNOWN_FRAME_TYPE, ord("Z"))]
    assert Receiver(PC).feed(_frame("C", b"\x77" + inner)) == [FrameError(ErrorCode.UNKNOWN_COMMAND, 0x77)]


def test_garbage_before_and_after_is_skipped_silently():
    garbage = bytes(b for b in range(256) if b != STX)
    stream = garbage + encode(Hover()) + garbage + encode(Resume()) + garbage
    rx = Receiver(PC)
    assert rx.feed(stream) == [Hover(), Resume()]
    assert rx.pending_bytes == 0


def test_incomplete_frame_is_kept_bounded():
    rx = Receiver(PC)
    opening = bytes([STX, ord("C"), 255])
    assert rx.feed(opening + bytes(255)) == []
    assert rx.pending_bytes == MAX_FRAME - 1
    assert rx.feed(b"\x00") == [FrameError(ErrorCode.CHECKSUM, 0)]
    assert rx.pending_bytes == 0


def test_one_megabyte_of_random_bytes_then_ping():
    rng = np.random.default_rng(1)
    noise = rng.integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    events = Receiver(PC).feed(noise + FLUSH + encode(Ping(0xDEADBEEF)))
    assert events[-1] == Ping(0xDEADBEEF)
    assert all(isinstance(e, FrameError) for e in events[:-1])  # noise only ever yields errors here
    # Without the flush, a frame opened late in the noise may hold the ping back;
    # once that frame is complete (zeros after), its checksum fails and the ping is found
    # (on a live line the inter-byte timeout lets it go sooner: tests above).
    rx = Receiver(PC)
    events = rx.feed(noise + encode(Ping(0xDEADBEEF))) + rx.feed(FLUSH)
    assert Ping(0xDEADBEEF) in events


# --------------------------------------------------------------------------- the inter-byte timeout

TIMEOUT = INTER_BYTE_TIMEOUT_S
BOGUS = bytes([STX, ord("C"), 0xFF])  # what line noise left: a '$', a type, a large len
READ_TIMEOUT = 0.010  # the transport's: how often a quiet line is polled


def test_the_timeout_is_the_specs_50_ms_of_wall_time():
    assert INTER_BYTE_TIMEOUT_S == 0.050


def test_a_bogus_stx_with_a_large_len_holds_a_command_only_until_the_timeout():
    # The bug: noise ending in 24 43 FF swallowed the next 256 bytes, so a quiet
    # Bridge's command waited tens of seconds, then ran long after it gave up.
    rx = Receiver(PC)
    assert rx.feed(BOGUS, 10.0) == []
    assert rx.feed(encode(WritePort16(10121, 1)), 10.020) == []  # inside the bogus frame's payload
    assert rx.deadline_s == pytest.approx(10.020 + TIMEOUT)
    assert rx.poll(10.020 + 0.0499) == []  # not 50 ms yet: the frame may still be real
    events = rx.poll(10.020 + 0.0501)
    assert events == [FrameError(ErrorCode.BAD_LENGTH, ord("C"), timed_out=True), WritePort16(10121, 1)]
    assert events[0].to_error_report() == ErrorReport(3, ord("C"))  # error 3, detail: its type byte
    assert "inter-byte timeout" in events[0].reason
    assert rx.pending_bytes == 0 and rx.deadline_s is None
    assert rx.poll(20.0) == []  # nothing twice


def test_the_timer_restarts_with_every_byte_of_the_frame():
    rx = Receiver(PC)
    frame = encode(Ping(0xDEADBEEF))
    t = 0.0
    for k, byte in enumerate(frame[:-1]):  # one byte every 40 ms: slow, but never a 50 ms gap
        assert rx.feed(bytes([byte]), t) == []
        assert rx.poll(t + 0.040) == []
        t += 0.040
    assert rx.feed(frame[-1:], t) == [Ping(0xDEADBEEF)]


def test_a_frame_stopped_mid_way_is_abandoned_and_the_next_one_decoded():
    rx = Receiver(PC)
    assert rx.feed(encode(WritePort32(10119, 1500))[:6], 1.0) == []  # the sender died mid-frame
    assert rx.poll(1.051) == [FrameError(ErrorCode.BAD_LENGTH, ord("C"), timed_out=True)]
    assert rx.feed(encode(Hover()), 5.0) == [Hover()]


def test_a_lone_stx_times_out_with_detail_0():
    rx = Receiver(DSP)
    assert rx.feed(b"\x00\x11$", 0.0) == []
    assert rx.poll(0.06) == [FrameError(ErrorCode.BAD_LENGTH, 0, timed_out=True)]


def test_stale_frames_inside_the_abandoned_one_are_abandoned_at_the_same_poll():
    # '$ C FF', then a command, then another bogus opening: all old bytes, none complete.
    rx = Receiver(PC)
    rx.feed(BOGUS + encode(Hover()) + bytes([STX, ord("X"), 0x40]) + b"\x01\x02", 0.0)
    assert rx.poll(0.051) == [FrameError(ErrorCode.BAD_LENGTH, ord("C"), timed_out=True), Hover(),
                              FrameError(ErrorCode.BAD_LENGTH, ord("X"), timed_out=True)]
    assert rx.pending_bytes == 0


def test_only_a_poll_abandons_bytes_that_come_late_continue_the_frame():
    # A reader that was not scheduled for a while cannot tell a gap on the line from
    # its own lateness: bytes it hands over continue the frame, whatever their time.
    rx = Receiver(PC)
    frame = encode(Ping(3))
    assert rx.feed(frame[:4], 0.0) == []
    assert rx.feed(frame[4:], 7.0) == [Ping(3)]


def test_without_times_a_frame_never_times_out():
    rx = Receiver(PC)
    rx.feed(BOGUS + encode(Hover()))
    assert rx.deadline_s is None and rx.poll(1e9) == []
    assert rx.feed(FLUSH) == [FrameError(ErrorCode.CHECKSUM, 0), Hover()]


def test_poll_costs_nothing_and_reset_forgets_the_timer():
    rx = Receiver(PC)
    assert rx.poll(0.0) == [] and rx.deadline_s is None
    rx.feed(BOGUS, 0.0)
    rx.reset()
    assert rx.deadline_s is None and rx.poll(1.0) == []


def test_one_megabyte_of_noise_then_the_bogus_opening_then_a_command_at_the_next_poll():
    noise = np.random.default_rng(1).integers(0, 256, 1 << 20, dtype=np.uint8).tobytes()
    rx = Receiver(PC)
    events = []
    t = 0.0
    for i in range(0, len(noise), 4096):  # as a reader gets it: 4 KB chunks, no gap
        events += rx.feed(noise[i:i + 4096], t)
        t += 0.0004
    events += rx.feed(BOGUS, t)
    events += rx.feed(encode(Ping(0xDEADBEEF)), t + 0.001)
    last_byte = t + 0.001
    answered_at = None
    for k in range(1, 20):  # the transport's reader: one poll per empty 10 ms read
        out = rx.poll(last_byte + k * READ_TIMEOUT)
        events += out
        if Ping(0xDEADBEEF) in out:
            answered_at = last_byte + k * READ_TIMEOUT
            break
    assert answered_at is not None and answered_at - last_byte <= TIMEOUT + READ_TIMEOUT + 1e-9
    assert events.count(Ping(0xDEADBEEF)) == 1 and all(isinstance(e, FrameError) for e in events[:-1])


# --------------------------------------------------------------------------- API manners


def test_next_event_and_feed():
    rx = Receiver(PC)
    assert rx.next_event() is NEED_DATA
    rx.receive_data(encode(Hover()) + encode(Resume()) + encode(Hover())[:2])
    assert rx.next_event() == Hover()
    assert rx.next_event() == Resume()
    assert rx.next_event() is NEED_DATA
    assert rx.pending_bytes == 2
    rx.receive_data(b"")
    assert rx.next_event() is NEED_DATA
    assert rx.feed(encode(Hover())[2:]) == [Hover()]
    assert repr(NEED_DATA) == "NEED_DATA"


def test_receive_data_takes_any_bytes_like():
    rx = Receiver(PC)
    frame = encode(Ping(5))
    assert rx.feed(bytearray(frame[:3])) + rx.feed(memoryview(frame)[3:]) == [Ping(5)]


def test_reset_drops_partial_frame_and_events():
    rx = Receiver(PC)
    rx.receive_data(encode(Hover()) + b"$C\x05")
    rx.reset()
    assert rx.next_event() is NEED_DATA and rx.pending_bytes == 0
    assert rx.feed(encode(Resume())) == [Resume()]


def test_receiver_needs_a_direction():
    with pytest.raises(TypeError):
        Receiver("pc_to_dsp")  # type: ignore[arg-type]
    assert Receiver(DSP).direction is DSP


def test_messages_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Ping(1).token = 2  # type: ignore[misc]


# --------------------------------------------------------------------------- encoder refuses misuse

OUT_OF_RANGE = [
    pytest.param(WritePort16(70000, 1), "WritePort16.port", id="write16-port-too-big"),
    pytest.param(WritePort16(10000, -1), "WritePort16.value", id="write16-value-negative"),
    pytest.param(WritePort32(10119, 2**31), "WritePort32.value", id="write32-value-too-big"),
    pytest.param(ReadPort(-1), "ReadPort.port", id="read-port-negative"),
    pytest.param(Ping(2**32), "Ping.token", id="ping-token-too-big"),
    pytest.param(GeoWaypoint(2**31, 0, 0, 0.0), "GeoWaypoint.lat_e7", id="geo-lat-too-big"),
    pytest.param(CartesianWaypoint(0.0, 1e39, 0.0, 0.0), "CartesianWaypoint.north_m", id="cartesian-beyond-f32"),
    pytest.param(ClearWaypointsAck(65536), "ClearWaypointsAck.cleared", id="cleared-too-big"),
    pytest.param(PingAck(1, -1), "PingAck.dsp_time_ms", id="ping-ack-time-negative"),
    pytest.param(ErrorReport(70000, 0), "ErrorReport.code", id="error-code-too-big"),
    pytest.param(FlowControl(2), "FlowControl.may_send", id="flow-not-bool"),  # type: ignore[arg-type]
    pytest.param(StateReport(0x100, 0), "unknown group bits", id="state-unknown-mask-bit"),
    pytest.param(StateReport(0x80, 0), "health is None", id="state-health-bit-without-group"),
    pytest.param(StateReport(0x10000, 0), "StateReport.mask", id="state-mask-too-big"),
    pytest.param(StateReport(0x01, 0), "position is None", id="state-bit-without-group"),
    pytest.param(StateReport(0x00, 0, rotor=Rotor(1)), "lacks bit", id="state-group-without-bit"),
    pytest.param(StateReport(0, -1), "StateReport.dsp_time_ms", id="state-time-negative"),
    pytest.param(StateReport.of(0, servos=Servos(40000, 0, 0, 0, 0)), "StateReport.servos.spc", id="servo-beyond-i16"),
    pytest.param(StateReport.of(0, status=Status(1, 0, 0, 256, 16)), "StateReport.status.queued", id="queued-beyond-u8"),
]


@pytest.mark.parametrize(("message", "what"), OUT_OF_RANGE)
def test_encoder_refuses_out_of_range(message, what):
    with pytest.raises(ValueError, match=what.replace(".", r"\.")):
        encode(message)


@pytest.mark.parametrize(
    "message",
    [
        pytest.param(WritePort16(1.5, 0), id="float-port"),  # type: ignore[arg-type]
        pytest.param(GeoWaypoint(0, 0, 0, "north"), id="text-heading"),  # type: ignore[arg-type]
        pytest.param(StateReport(0x10, 0, rotor=1200), id="rotor-not-a-record"),  # type: ignore[arg-type]
        pytest.param("hello", id="not-a-message"),
        pytest.param(Command(), id="bare-command-base"),
        pytest.param(FrameError(ErrorCode.CHECKSUM, 0), id="local-event-is-not-a-wire-message"),
    ],
)
def test_encoder_refuses_wrong_types(message):
    with pytest.raises(TypeError):
        encode(message)


def test_encode_frame_refuses_misuse():
    with pytest.raises(ValueError, match="255"):
        encode_frame(ord("C"), bytes(256))
    with pytest.raises(ValueError, match="frame type"):
        encode_frame(256, b"")
    assert len(encode_frame(ord("C"), bytes(255))) == MAX_FRAME


def test_numpy_integers_are_accepted():
    assert encode(WritePort32(np.uint16(10119), np.int64(1500))) == bytes.fromhex("24 43 07 02 87 27 DC 05 00 00 25")


# --------------------------------------------------------------------------- properties

_WIRE = {
    "u8": st.integers(0, 0xFF),
    "u16": st.integers(0, 0xFFFF),
    "i16": st.integers(-0x8000, 0x7FFF),
    "u32": st.integers(0, 0xFFFF_FFFF),
    "i32": st.integers(-0x8000_0000, 0x7FFF_FFFF),
    "f32": st.floats(width=32, allow_nan=False),
}


def _records(cls):
    return st.builds(cls, *[_WIRE[f.metadata["wire"]] for f in dataclasses.fields(cls)])


_state_reports = st.builds(
    StateReport.of,
    _WIRE["u32"],
    position=st.none() | _records(Position),
    velocity=st.none() | _records(Velocity),
    attitude=st.none() | _records(Attitude),
    rates=st.none() | _records(AngularRates),
    rotor=st.none() | _records(Rotor),
    servos=st.none() | _records(Servos),
    status=st.none() | _records(Status),
)

MESSAGES = {
    PC: st.one_of(
        *[_records(c) for c in COMMAND_CLASSES.values()], _records(GeoWaypoint), _records(CartesianWaypoint)
    ),
    DSP: st.one_of(
        *[_records(c) for c in ACK_CLASSES.values()],
        st.builds(FlowControl, st.booleans()),
        _records(ErrorReport),
        _state_reports,
    ),
}

_directions = st.sampled_from([PC, DSP])

# Stream pieces that make frames likely: raw bytes rich in '$' and type letters,
# valid frames of any type (checksum right), broken and truncated ones.
_frame_letters = st.sampled_from([STX] + [int(t) for t in FrameType] + [0x00, 0x01, 0x05, 0x10, 0x20, 0x30, 0xFF])
_raw = st.binary(max_size=40) | st.lists(_frame_letters, max_size=20).map(bytes)
_any_frame = st.builds(encode_frame, st.sampled_from([int(t) for t in FrameType] + [0x24, 0x5A]), st.binary(max_size=30))
_pc_frames = MESSAGES[PC].map(encode)
_dsp_frames = MESSAGES[DSP].map(encode)
_whole = _any_frame | _pc_frames | _dsp_frames
_piece = (
    _raw
    | _whole
    | _whole.map(_bad_checksum)
    | st.tuples(_whole, st.integers(1, 30)).map(lambda fn: fn[0][: fn[1]])
)
_streams = st.lists(_piece, max_size=12).map(b"".join)


def _chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


def reference_outcomes(data: bytes) -> list[bytes | None]:
    """A literal byte-at-a-time receiver, as in ``procesa_caracter_del_PC``.

    Returns one outcome per completed frame: None for a checksum mismatch (after
    which the frame's bytes after its STX are processed again), else the frame.
    """
    hunt, read_type, read_len, read_body = range(4)
    state = hunt
    pending = deque(data)
    frame = bytearray()
    remaining = 0
    outcomes: list[bytes | None] = []
    while pending:
        byte = pending.popleft()
        if state == hunt:
            if byte == STX:
                frame = bytearray([byte])
                state = read_type
        elif state == read_type:
            frame.append(byte)
            state = read_len
        elif state == read_len:
            frame.append(byte)
            remaining = byte + 1
            state = read_body
        else:
            frame.append(byte)
            remaining -= 1
            if remaining == 0:
                if sum(frame[1:]) % 256:
                    outcomes.append(None)
                    pending.extendleft(reversed(frame[1:]))
                else:
                    outcomes.append(bytes(frame))
                state = hunt
    return outcomes


@settings(deadline=None, derandomize=True, max_examples=300)
@given(direction=_directions, data=st.binary(max_size=2000), cuts=st.lists(st.integers(0, 2000), max_size=20))
def test_arbitrary_bytes_never_raise(direction, data, cuts):
    rx = Receiver(direction)
    events = []
    for chunk in _chunked(data, cuts):
        events += rx.feed(chunk)
        assert rx.pending_bytes < MAX_FRAME
    for event in events:
        assert isinstance(event, FrameError) or type(event).__module__ == "protocol.dsp.messages"


@settings(deadline=None, derandomize=True, max_examples=300)
@given(direction=_directions, data=_streams, cuts=st.lists(st.integers(0, 500), max_size=10))
def test_receiver_matches_the_byte_at_a_time_reference(direction, data, cuts):
    expected = []
    for outcome in reference_outcomes(data):
        if outcome is None:
            expected.append(FrameError(ErrorCode.CHECKSUM, 0))
        else:
            # A single complete frame on its own: decoding is covered by the vectors.
            expected += Receiver(direction).feed(outcome)
    rx = Receiver(direction)
    events = []
    for chunk in _chunked(data, cuts):
        events += rx.feed(chunk)
    assert _comparable(events) == _comparable(expected)


def _comparable(events):
    # NaN != NaN, so compare by repr (which is exact for the f32 values here).
    return [repr(e) for e in events]


@settings(deadline=None, derandomize=True, max_examples=300)
@given(data=st.data(), direction=_directions, garbage=_streams | st.binary(max_size=600))
def test_valid_frame_after_any_garbage_is_decoded_last(data, direction, garbage):
    message = data.draw(MESSAGES[direction])
    events = Receiver(direction).feed(garbage + FLUSH + encode(message))
    assert events[-1] == message


@settings(deadline=None, derandomize=True, max_examples=200)
@given(data=st.data(), direction=_directions, garbage=st.binary(max_size=600))
def test_valid_frame_after_garbage_without_stx_is_the_only_event(data, direction, garbage):
    message = data.draw(MESSAGES[direction])
    garbage = garbage.replace(bytes([STX]), b"")
    assert Receiver(direction).feed(garbage + encode(message) + garbage) == [message]


@settings(deadline=None, derandomize=True, max_examples=300)
@given(data=st.data(), direction=_directions)
def test_every_message_round_trips(data, direction):
    message = data.draw(MESSAGES[direction])
    assert Receiver(direction).feed(encode(message)) == [message]


def test_receive_data_refuses_an_int():
    with pytest.raises(TypeError):
        Receiver(PC).receive_data(5)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- the inter-byte timeout, properties


def reference_timed_outcomes(schedule) -> list:
    """A literal byte-at-a-time receiver with the inter-byte timeout.

    ``schedule`` is a list of ``(time, bytes)`` (bytes arrive) and ``(time,
    None)`` (the line is quiet up to then: a poll). Outcomes: None for a
    checksum mismatch, ``("timeout", detail)`` for an abandoned frame, else
    the frame's bytes.
    """
    hunt, read_type, read_len, read_body = range(4)
    state, frame, remaining, last = hunt, bytearray(), 0, None
    outcomes: list = []

    def run(pending: deque) -> None:
        nonlocal state, frame, remaining
        while pending:
            byte = pending.popleft()
            if state == hunt:
                if byte == STX:
                    frame, state = bytearray([byte]), read_type
            elif state == read_type:
                frame.append(byte)
                state = read_len
            elif state == read_len:
                frame.append(byte)
                remaining, state = byte + 1, read_body
            else:
                frame.append(byte)
                remaining -= 1
                if remaining == 0:
                    if sum(frame[1:]) % 256:
                        outcomes.append(None)
                        pending.extendleft(reversed(frame[1:]))
                    else:
                        outcomes.append(bytes(frame))
                    state = hunt

    for t, data in schedule:
        if data is not None:
            run(deque(data))
            if data:  # no byte, no news: b"" is not an arrival
                last = t
        else:
            while state != hunt and t - last > INTER_BYTE_TIMEOUT_S:
                outcomes.append(("timeout", frame[1] if len(frame) > 1 else 0))
                state = hunt
                run(deque(frame[1:]))
    return outcomes


_gaps = st.sampled_from([0.0, 0.001, 0.010, 0.049, 0.0505, 0.051, 0.2, 30.0])
# What noise leaves behind: a frame's opening ('$', a type, a len), alone or stacked.
_opening = st.builds(lambda t, n: bytes([STX, t, n]), _frame_letters, st.integers(0, 255))
_timed_piece = _piece | _opening | st.lists(_opening | _whole, min_size=2, max_size=4).map(b"".join)
_timed_schedules = st.lists(st.tuples(_gaps, _timed_piece, st.booleans()), max_size=12)


@settings(deadline=None, derandomize=True, max_examples=400)
@given(direction=_directions, steps=_timed_schedules, tail=_gaps)
def test_receiver_with_timeouts_matches_the_timed_byte_at_a_time_reference(direction, steps, tail):
    schedule, t = [], 0.0
    for gap, piece, poll_first in steps:
        t += gap
        if poll_first:
            schedule.append((t, None))  # the reader found the line quiet until now
        schedule.append((t, piece))
    schedule.append((t + tail, None))
    expected = []
    for outcome in reference_timed_outcomes(schedule):
        if outcome is None:
            expected.append(FrameError(ErrorCode.CHECKSUM, 0))
        elif isinstance(outcome, tuple):
            expected.append(FrameError(ErrorCode.BAD_LENGTH, outcome[1], timed_out=True))
        else:
            expected += Receiver(direction).feed(outcome)
    rx = Receiver(direction)
    events = []
    for when, piece in schedule:
        events += rx.poll(when) if piece is None else rx.feed(piece, when)
    assert _comparable(events) == _comparable(expected)


@settings(deadline=None, derandomize=True, max_examples=300)
@given(data=st.data(), direction=_directions, garbage=_streams | st.binary(max_size=600),
       gap=st.sampled_from([0.0, 0.005, 0.030]))
def test_after_any_noise_the_next_frame_is_out_by_the_first_poll_after_50_ms(data, direction, garbage, gap):
    """What a Bridge sees: its command, sent after any noise, is decoded <= 60 ms after its last byte.

    The reader is the transport's: bytes stamped when read, then one poll per
    empty 10 ms read. No FLUSH: nothing but the timeout lets the frame out.
    """
    message = data.draw(MESSAGES[direction])
    rx = Receiver(direction)
    events = rx.feed(garbage, 0.0) + rx.feed(encode(message), gap)
    polls = 0
    while repr(message) not in _comparable(events):  # by repr: NaN != NaN
        polls += 1
        assert polls * READ_TIMEOUT <= TIMEOUT + READ_TIMEOUT + 1e-9, "held back beyond the timeout"
        events += rx.poll(gap + polls * READ_TIMEOUT)
    assert rx.poll(gap + 1.0) == [] or rx.pending_bytes == 0
