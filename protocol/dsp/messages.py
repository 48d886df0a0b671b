"""Typed messages of the DSP serial protocol (PCComm v1), both directions.

Every message on the wire is one frozen dataclass here; the receiver turns bytes
into these, :func:`protocol.dsp.encoder.encode` turns these into bytes. Fields are
in the protocol's own units and integer types (``lat_e7`` in 1e-7 degree,
``alt_mm`` in mm, angles in rad as ``f32``); converting to the model's SI units is
the vehicle's business, not the codec's.

Each field carries its wire type (``u8``, ``u16``, ``i16``, ``u32``, ``i32``,
``f32``) in its dataclass metadata under ``"wire"``, in wire order: that is the
single description of every payload layout, read by the encoder and the
receiver. Construction does not validate (the receiver builds messages from
values that fit by construction, and must be fast); :func:`encode` does, and
raises ``ValueError`` for a value that does not fit its wire type.

``f32`` fields hold Python floats; a decoded one is exactly representable as
binary32, so ``decode(encode(m)) == m`` holds when every float of ``m`` is too
(and is not NaN). Non-finite floats are encodable on purpose: the DSP refuses such
a waypoint with error 10, and tests must be able to send one.

PC -> DSP: the commands (:class:`Command` subclasses), :class:`GeoWaypoint`,
:class:`CartesianWaypoint`.
DSP -> PC: the acks (:class:`Ack` subclasses, one per command, each with the
typed content of that command's ack), :class:`FlowControl`, :class:`ErrorReport`,
:class:`StateReport` with its optional group records.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Union

from sitl.core.errors import describe

from .frames import CommandCode, StateGroup

__all__ = [
    # PC -> DSP
    "Command",
    "WritePort16",
    "WritePort32",
    "ReadPort",
    "StateTxOn",
    "StateTxOff",
    "Hover",
    "Resume",
    "ClearWaypoints",
    "Ping",
    "GeoWaypoint",
    "CartesianWaypoint",
    "PcMessage",
    # DSP -> PC
    "Ack",
    "WritePort16Ack",
    "WritePort32Ack",
    "ReadPortAck",
    "StateTxOnAck",
    "StateTxOffAck",
    "HoverAck",
    "ResumeAck",
    "ClearWaypointsAck",
    "PingAck",
    "FlowControl",
    "ErrorReport",
    "Position",
    "Velocity",
    "Attitude",
    "AngularRates",
    "Rotor",
    "Servos",
    "Status",
    "Health",
    "StateReport",
    "DspMessage",
    "Message",
    "COMMAND_CLASSES",
    "ACK_CLASSES",
    "STATE_GROUP_CLASSES",
]


def _wire(wire_type: str) -> Any:
    """A dataclass field whose wire type is ``wire_type``."""
    return dataclasses.field(metadata={"wire": wire_type})


# --------------------------------------------------------------------------- PC -> DSP


@dataclass(frozen=True, slots=True)
class Command:
    """Base of the ``C`` frames. ``code`` is the command code (class attribute)."""

    code: ClassVar[CommandCode]


@dataclass(frozen=True, slots=True)
class WritePort16(Command):
    """PV_WRITE16: write ``value`` (u16) to the 16-bit virtual ``port`` (u16)."""

    code: ClassVar[CommandCode] = CommandCode.PV_WRITE16
    port: int = _wire("u16")
    value: int = _wire("u16")


@dataclass(frozen=True, slots=True)
class WritePort32(Command):
    """PV_WRITE32: write ``value`` (i32) to the 32-bit virtual ``port`` (u16)."""

    code: ClassVar[CommandCode] = CommandCode.PV_WRITE32
    port: int = _wire("u16")
    value: int = _wire("i32")


@dataclass(frozen=True, slots=True)
class ReadPort(Command):
    """PV_READ: read the virtual ``port`` (u16)."""

    code: ClassVar[CommandCode] = CommandCode.PV_READ
    port: int = _wire("u16")


@dataclass(frozen=True, slots=True)
class StateTxOn(Command):
    """STATE_TX_ON: start the state stream (one ``S`` frame per control period)."""

    code: ClassVar[CommandCode] = CommandCode.STATE_TX_ON


@dataclass(frozen=True, slots=True)
class StateTxOff(Command):
    """STATE_TX_OFF: stop the state stream."""

    code: ClassVar[CommandCode] = CommandCode.STATE_TX_OFF


@dataclass(frozen=True, slots=True)
class Hover(Command):
    """HOVER: stop and hold; the active and queued waypoints are kept."""

    code: ClassVar[CommandCode] = CommandCode.HOVER


@dataclass(frozen=True, slots=True)
class Resume(Command):
    """RESUME: carry on to the active waypoint."""

    code: ClassVar[CommandCode] = CommandCode.RESUME


@dataclass(frozen=True, slots=True)
class ClearWaypoints(Command):
    """CLEAR_WAYPOINTS: drop the queued waypoints and the active one."""

    code: ClassVar[CommandCode] = CommandCode.CLEAR_WAYPOINTS


@dataclass(frozen=True, slots=True)
class Ping(Command):
    """PING with a ``token`` (u32) the ack echoes."""

    code: ClassVar[CommandCode] = CommandCode.PING
    token: int = _wire("u32")


@dataclass(frozen=True, slots=True)
class GeoWaypoint:
    """A ``G`` frame: waypoint in geographic coordinates.

    ``lat_e7``, ``lon_e7`` (i32, 1e-7 degree), ``alt_mm`` (i32, mm above home),
    ``heading_rad`` (f32, 0 North, positive counter-clockwise).
    """

    lat_e7: int = _wire("i32")
    lon_e7: int = _wire("i32")
    alt_mm: int = _wire("i32")
    heading_rad: float = _wire("f32")


@dataclass(frozen=True, slots=True)
class CartesianWaypoint:
    """An ``X`` frame: waypoint in metres from home (f32 each), and ``heading_rad`` (f32)."""

    east_m: float = _wire("f32")
    north_m: float = _wire("f32")
    up_m: float = _wire("f32")
    heading_rad: float = _wire("f32")


PcMessage = Union[Command, GeoWaypoint, CartesianWaypoint]
"""Anything the PC sends to the DSP."""


# --------------------------------------------------------------------------- DSP -> PC


@dataclass(frozen=True, slots=True)
class Ack:
    """Base of the ``A`` frames: the ack of an accepted command with ``code`` (class attribute).

    There is one subclass per command; ``ack.code == command.code`` pairs them.
    """

    code: ClassVar[CommandCode]


@dataclass(frozen=True, slots=True)
class WritePort16Ack(Ack):
    """Ack of PV_WRITE16: ``port`` (u16) and ``value`` (u16) as stored."""

    code: ClassVar[CommandCode] = CommandCode.PV_WRITE16
    port: int = _wire("u16")
    value: int = _wire("u16")


@dataclass(frozen=True, slots=True)
class WritePort32Ack(Ack):
    """Ack of PV_WRITE32: ``port`` (u16) and ``value`` (i32) as stored."""

    code: ClassVar[CommandCode] = CommandCode.PV_WRITE32
    port: int = _wire("u16")
    value: int = _wire("i32")


@dataclass(frozen=True, slots=True)
class ReadPortAck(Ack):
    """Ack of PV_READ: ``port`` (u16) and its ``value`` (i32; 16-bit ports widened)."""

    code: ClassVar[CommandCode] = CommandCode.PV_READ
    port: int = _wire("u16")
    value: int = _wire("i32")


@dataclass(frozen=True, slots=True)
class StateTxOnAck(Ack):
    """Ack of STATE_TX_ON (no content)."""

    code: ClassVar[CommandCode] = CommandCode.STATE_TX_ON


@dataclass(frozen=True, slots=True)
class StateTxOffAck(Ack):
    """Ack of STATE_TX_OFF (no content)."""

    code: ClassVar[CommandCode] = CommandCode.STATE_TX_OFF


@dataclass(frozen=True, slots=True)
class HoverAck(Ack):
    """Ack of HOVER (no content)."""

    code: ClassVar[CommandCode] = CommandCode.HOVER


@dataclass(frozen=True, slots=True)
class ResumeAck(Ack):
    """Ack of RESUME (no content)."""

    code: ClassVar[CommandCode] = CommandCode.RESUME


@dataclass(frozen=True, slots=True)
class ClearWaypointsAck(Ack):
    """Ack of CLEAR_WAYPOINTS: ``cleared`` (u16) waypoints dropped, the active one included."""

    code: ClassVar[CommandCode] = CommandCode.CLEAR_WAYPOINTS
    cleared: int = _wire("u16")


@dataclass(frozen=True, slots=True)
class PingAck(Ack):
    """Ack of PING: the ``token`` (u32) echoed and ``dsp_time_ms`` (u32, ms since start)."""

    code: ClassVar[CommandCode] = CommandCode.PING
    token: int = _wire("u32")
    dsp_time_ms: int = _wire("u32")


@dataclass(frozen=True, slots=True)
class FlowControl:
    """An ``F`` frame: ``may_send`` True if the waypoint buffer has room (wire ``u8`` 1/0)."""

    may_send: bool = _wire("u8")


@dataclass(frozen=True, slots=True)
class ErrorReport:
    """An ``E`` frame: error ``code`` (u16) and ``detail`` (u16: frame type, command code or port)."""

    code: int = _wire("u16")
    detail: int = _wire("u16")

    @property
    def reason(self) -> str:
        """The meaning of ``code`` (``sitl.core.errors.describe``)."""
        return describe(self.code)


@dataclass(frozen=True, slots=True)
class Position:
    """State group bit 0: ``lat_e7``, ``lon_e7`` (i32, 1e-7 degree), ``alt_mm`` (i32, mm above home)."""

    lat_e7: int = _wire("i32")
    lon_e7: int = _wire("i32")
    alt_mm: int = _wire("i32")


@dataclass(frozen=True, slots=True)
class Velocity:
    """State group bit 1: velocity in mm/s (i32 each), north, east, up."""

    v_north_mm_s: int = _wire("i32")
    v_east_mm_s: int = _wire("i32")
    v_up_mm_s: int = _wire("i32")


@dataclass(frozen=True, slots=True)
class Attitude:
    """State group bit 2: ``roll_rad``, ``pitch_rad``, ``yaw_rad`` (f32; yaw as a heading)."""

    roll_rad: float = _wire("f32")
    pitch_rad: float = _wire("f32")
    yaw_rad: float = _wire("f32")


@dataclass(frozen=True, slots=True)
class AngularRates:
    """State group bit 3: body rates ``wx``, ``wy``, ``wz`` in rad/s (f32)."""

    wx_rad_s: float = _wire("f32")
    wy_rad_s: float = _wire("f32")
    wz_rad_s: float = _wire("f32")


@dataclass(frozen=True, slots=True)
class Rotor:
    """State group bit 4: ``rotor_rpm`` (u16)."""

    rotor_rpm: int = _wire("u16")


@dataclass(frozen=True, slots=True)
class Servos:
    """State group bit 5: servo commands (i16): collective, cyclic x, cyclic y, tail rotor, throttle."""

    spc: int = _wire("i16")
    spx: int = _wire("i16")
    spy: int = _wire("i16")
    sph: int = _wire("i16")
    sth: int = _wire("i16")


@dataclass(frozen=True, slots=True)
class Status:
    """State group bit 6 (u8 each).

    ``flying`` (0 NOT_FLYING, 1 FLYING), ``waypoint_reached``, ``hover``,
    ``queued`` (waypoints waiting, not the one being flown), ``capacity``.
    """

    flying: int = _wire("u8")
    waypoint_reached: int = _wire("u8")
    hover: int = _wire("u8")
    queued: int = _wire("u8")
    capacity: int = _wire("u8")


@dataclass(frozen=True, slots=True)
class Health:
    """State group bit 7 (an addition to the source's protocol).

    ``faults`` (u16): bit set = fault active -- 0 GPS lost, 1 attitude
    sensor, 2 rotor-speed sensor, 3 collective servo, 4 cyclic-x servo,
    5 cyclic-y servo, 6 tail-rotor servo (or tail rotor), 7 throttle servo,
    8 engine out, 9 ground link lost, 10 crashed; ``failsafe`` (u8): 0 none,
    1 hover, 2 landing, 3 returning home.
    """

    faults: int = _wire("u16")
    failsafe: int = _wire("u8")


@dataclass(frozen=True, slots=True)
class StateReport:
    """An ``S`` frame: ``mask`` (u16), ``dsp_time_ms`` (u32), then the groups whose bit is set.

    A group attribute is a record iff its bit is set in ``mask``, else None; the
    encoder checks this. :meth:`of` builds a report with the mask derived from the
    groups given.
    """

    mask: int
    dsp_time_ms: int
    position: Position | None = None
    velocity: Velocity | None = None
    attitude: Attitude | None = None
    rates: AngularRates | None = None
    rotor: Rotor | None = None
    servos: Servos | None = None
    status: Status | None = None
    health: Health | None = None

    @classmethod
    def of(
        cls,
        dsp_time_ms: int,
        *,
        position: Position | None = None,
        velocity: Velocity | None = None,
        attitude: Attitude | None = None,
        rates: AngularRates | None = None,
        rotor: Rotor | None = None,
        servos: Servos | None = None,
        status: Status | None = None,
        health: Health | None = None,
    ) -> StateReport:
        """A report carrying exactly the groups given, with the matching mask."""
        groups = (position, velocity, attitude, rates, rotor, servos, status, health)
        mask = 0
        for bit, group in zip(STATE_GROUP_CLASSES, groups):
            if group is not None:
                mask |= int(bit)
        return cls(mask, dsp_time_ms, *groups)


DspMessage = Union[Ack, FlowControl, ErrorReport, StateReport]
"""Anything the DSP sends to the PC."""

Message = Union[PcMessage, DspMessage]
"""Anything on the wire, either direction."""

COMMAND_CLASSES: dict[CommandCode, type[Command]] = {
    c.code: c
    for c in (WritePort16, WritePort32, ReadPort, StateTxOn, StateTxOff, Hover, Resume, ClearWaypoints, Ping)
}
"""The command class of each command code."""

ACK_CLASSES: dict[CommandCode, type[Ack]] = {
    a.code: a
    for a in (
        WritePort16Ack,
        WritePort32Ack,
        ReadPortAck,
        StateTxOnAck,
        StateTxOffAck,
        HoverAck,
        ResumeAck,
        ClearWaypointsAck,
        PingAck,
    )
}
"""The ack class of each command code."""

STATE_GROUP_CLASSES: dict[StateGroup, type] = {
    StateGroup.POSITION: Position,
    StateGroup.VELOCITY: Velocity,
    StateGroup.ATTITUDE: Attitude,
    StateGroup.RATES: AngularRates,
    StateGroup.ROTOR: Rotor,
    StateGroup.SERVOS: Servos,
    StateGroup.STATUS: Status,
    StateGroup.HEALTH: Health,
}
"""The record class of each state group, in bit order (= the order of :class:`StateReport`'s groups)."""
