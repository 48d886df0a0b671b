"""Property tests of the sans-IO link (hypothesis, derandomised): arbitrary messages of every type the
vehicle handles, every field at its extremes (NaN, +-inf, +-1e38, wire min/max, out of wire range where
pymavlink's Python API lets a value through), in every flavour, mode and phase. Whatever arrives, the link
never fails inside, every command gets exactly one COMMAND_ACK (DENIED for a sender without authority), and
every message it sends encodes."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mavlink_support import HOME, NAN, Harness, waypoint

from protocol.mavlink.authority import Authority, parse_gcs_address
from protocol.mavlink.codec import Encoder, fits_the_wire
from protocol.mavlink.io_channels import Peer
from protocol.mavlink.command_table import COMMAND_HANDLERS
from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.vehicle_link import VehicleLink
from sitl.core import tuning
from sitl.core.vehicle import FlightPhase

HANDLED = sorted(set(VehicleLink.MESSAGE_HANDLERS) | {"HEARTBEAT", "MISSION_CURRENT", "SYSTEM_TIME"})
"""Every type the link acts on, plus a few it only hears."""
CLASSES = {cls.msgname: cls for cls in mav.mavlink_map.values() if cls.msgname in HANDLED}

_INT_RANGES = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
               "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
               "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
_FLOATS = st.one_of(st.sampled_from([NAN, math.inf, -math.inf, 1e38, -1e38, 3.4e38, -3.4e38, 0.0, -0.0, 1.0,
                                     -1.0, -2.0, 2.0, 0.5, 1e-9, 21196.0, 70000.0, 3e9, 1e6]),
                    st.floats(allow_nan=True, allow_infinity=True, width=32))


def _int_field(kind: str, name: str):
    lo, hi = _INT_RANGES[kind]
    extremes = [lo, hi, 0, 1, lo - 1, hi + 1, -1]
    if name in ("target_system",):
        return st.sampled_from([1, 1, 1, 0, 2, 255])
    if name == "target_component":
        return st.sampled_from([1, 1, 0, 190])
    if name == "command":
        return st.one_of(st.sampled_from(sorted(COMMAND_HANDLERS)), st.integers(lo, hi), st.sampled_from(extremes))
    if name == "mission_type":
        return st.sampled_from([0, 0, 1, 2, 255, 256])
    return st.one_of(st.sampled_from(extremes), st.integers(lo, hi))


def _field(cls, name: str):
    kind = dict(zip(cls.fieldnames, cls.fieldtypes))[name]
    length = dict(zip(cls.ordered_fieldnames, cls.array_lengths))[name]
    if kind == "char":
        return st.one_of(st.sampled_from([b"MIS_TAKEOFF_ALT", b"HERO_CLIMB", b"HERO_SERVO_LAG", b"HERO_BUF_CAP",
                                          b"RTL_RETURN_ALT", b"HERO_TOL_Z", b"", b"\xff" * 16]),
                         st.binary(max_size=length or 16))
    one = _FLOATS if kind in ("float", "double") else _int_field(kind, name)
    if length:
        small = st.integers(0, 255) if kind == "uint8_t" else one
        return st.lists(small, min_size=length, max_size=length)
    return one


@st.composite
def messages(draw):
    name = draw(st.sampled_from(sorted(CLASSES)))
    cls = CLASSES[name]
    return cls(*[draw(_field(cls, f)) for f in cls.fieldnames])


STATES = ("landed", "armed", "taking_off", "hold", "mission", "guided", "rtl", "landing")
_HARNESSES: dict[str, Harness] = {}


STRANGER = Peer(0, "udp", ("127.0.0.2", 9))
"""A sender outside the allow-list: telemetry, no authority."""


def _harness(flavour: str) -> Harness:
    h = _HARNESSES.get(flavour)
    if h is None:
        h = _HARNESSES[flavour] = Harness(flavour, authority=Authority(addresses=(parse_gcs_address("127.0.0.1"),)))
    return h


_DEFAULTS: dict[str, float] = {}


def _restore(h: Harness) -> None:
    """Parameters back to their defaults (a drawn PARAM_SET may have changed any)."""
    if not _DEFAULTS:
        fresh = Harness().vehicle
        _DEFAULTS.update({name: tuning.get_tuning(fresh, name) for name in tuning.TUNABLES})
        _DEFAULTS.update(takeoff_height_mm=1500.0, climb_rate_mm_s=1500.0)  # short climbs and descents: fast driving
    for name, value in _DEFAULTS.items():
        if tuning.get_tuning(h.vehicle, name) != value:
            tuning.set_tuning(h.vehicle, name, value)


def _ground(h: Harness) -> None:
    v = h.vehicle
    if v.hover:
        v.set_hover(False)  # the test's own hand on the vehicle: a drawn pause must not hold it in the air
    if v.phase in (FlightPhase.TAKING_OFF, FlightPhase.FLYING):
        if v.phase is FlightPhase.TAKING_OFF:
            h.run_until(lambda: v.phase is not FlightPhase.TAKING_OFF or not v.armed, 3000)
        if v.phase is FlightPhase.FLYING:
            assert h.command(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    if v.phase is FlightPhase.LANDING:
        h.run_until(lambda: v.phase is FlightPhase.LANDED, 6000)


def _drive(h: Harness, state: str) -> None:
    """Put the vehicle and the link in ``state`` with ordinary commands, as a new ground station."""
    _restore(h)
    # a new allowed station: no retry memory, no transfer of an earlier example's station
    h.peer = Peer(0, "udp", ("127.0.0.1", 1024 + h.vehicle.steps % 60000))
    h.inbox.clear()
    h.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
    _ground(h)
    v = h.vehicle
    h.step(2)
    if state == "landed":
        if v.armed:
            assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mav.MAV_RESULT_ACCEPTED
        return
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    if state == "armed":
        return
    if h.flavour.name == "ardupilot":
        assert h.mode("GUIDED") == mav.MAV_RESULT_ACCEPTED
        assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, 1.5) == mav.MAV_RESULT_ACCEPTED
    else:
        assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == mav.MAV_RESULT_ACCEPTED
    if state == "taking_off":
        h.step(3)
        return
    h.run_until(lambda: v.phase is FlightPhase.FLYING, 3000)
    if state == "hold":
        return
    if state == "mission":
        first = 1 if h.flavour.mission_home_slot else 0
        items = [waypoint(i, HOME, 0, 0, 3) for i in range(first)] + [
            waypoint(first + i, HOME, 5 * (i + 1), 0, 2) for i in range(3)]
        assert h.upload(items) == mav.MAV_MISSION_ACCEPTED
        assert h.command(mav.MAV_CMD_MISSION_START) == mav.MAV_RESULT_ACCEPTED, [t.text for t in h.take("STATUSTEXT")]
    elif state == "guided":
        assert h.command(mav.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, NAN, NAN, HOME.alt_m + 2) == mav.MAV_RESULT_ACCEPTED
    elif state == "rtl":
        assert h.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mav.MAV_RESULT_ACCEPTED
    elif state == "landing":
        assert h.command(mav.MAV_CMD_NAV_LAND) == mav.MAV_RESULT_ACCEPTED
    h.step(3)


def _deliver(h: Harness, msg, peer) -> None:
    """``msg`` as a ground station sends it: packed when its fields fit the wire, else as pymavlink builds it."""
    try:
        h.send(msg, peer=peer)
        return
    except (struct.error, OverflowError, ValueError, TypeError, AttributeError, UnicodeError):
        pass
    msg._header = mav.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    h.link.receive(peer, msg, h.now)
    h.collect()


@settings(max_examples=120, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(flavour=st.sampled_from(["px4", "ardupilot", "generic"]), state=st.sampled_from(STATES),
       batch=st.lists(messages(), min_size=1, max_size=6))
def test_any_message_in_any_mode_and_phase_is_answered_and_encodes(flavour, state, batch):
    h = _harness(flavour)
    _drive(h, state)
    errors = h.link.errors
    encoder = Encoder(1)
    for msg in batch:
        for sender in (STRANGER, h.peer):  # without authority, then with it
            h.inbox.clear()
            h.other.clear()
            _deliver(h, msg, sender)  # h.collect encodes what the link sends its peer: unencodable ones raise
            answers = h.inbox if sender == h.peer else [m for p, m in h.other if p == sender]
            for m in answers:
                encoder.encode(m)
            acks = [m for m in answers if m.get_type() == "COMMAND_ACK"]
            if (msg.get_type() in ("COMMAND_LONG", "COMMAND_INT") and fits_the_wire(msg)
                    and msg.target_system in (0, 1) and msg.target_component in (0, 1)):
                assert len(acks) == 1 and acks[0].command == msg.command, (msg, acks)
                if sender == STRANGER:
                    assert acks[0].result == mav.MAV_RESULT_DENIED
            elif msg.get_type() != "SET_MODE":
                assert acks == [], (msg, acks)
        h.step(2)
    assert h.link.errors == errors, "a message failed inside the link (see the log)"


@pytest.mark.parametrize("param1", [70000.0, -1.0, 1e38, NAN, 65535.5])
def test_get_message_interval_out_of_range_is_denied_not_fatal(param1):
    h = Harness()
    assert h.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, param1) == mav.MAV_RESULT_DENIED
    assert h.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, 3e9) == mav.MAV_RESULT_DENIED
    assert h.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE) == mav.MAV_RESULT_ACCEPTED
    assert h.take("MESSAGE_INTERVAL")[-1].interval_us == 100_000
    assert h.link.errors == 0
