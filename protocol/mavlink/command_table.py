"""The commands the vehicle executes: one handler per MAV_CMD, in one table.

A handler takes the link's services and the command in hand
(:mod:`~protocol.mavlink.handler_context`: ``LinkServices``,
``CommandContext``) and returns the
MAV_RESULT, or raises :class:`~protocol.mavlink.commands.Refused` (or the
vehicle's :class:`~sitl.core.errors.DspError`) having changed nothing.
Messages a command answers with besides its COMMAND_ACK (HOME_POSITION,
AUTOPILOT_VERSION, ...) go to ``CommandContext.replies`` and are sent
after the ACK. A command with no handler is UNSUPPORTED.

To add a command, write a handler and put it in :data:`COMMAND_HANDLERS`
(or, for one link, in its ``commands`` dict).
"""

from __future__ import annotations

import math

from model.units import normalize_rad, rad_to_steps
from sitl.core.faults import FailureUnit, UnsupportedFailure, from_px4
from sitl.core.vehicle import FlightPhase, Waypoint

from .commands import ACCEPTED, DENIED, TEMPORARILY_REJECTED, UNSUPPORTED, Refused
from .dialect import ProtocolVersion
from .dialect import mavlink as mav
from .failure_injection import ENABLE_PARAM
from .flight import FORCE_DISARM_MAGIC, FlightTag
from .flavour import Mode
from .handler_context import CommandContext, CommandHandler, LinkServices
from .modes import Request

__all__ = ["COMMAND_HANDLERS", "MAX_MESSAGE_ID", "MAX_INTERVAL_US"]

MAX_MESSAGE_ID = (1 << 24) - 1
"""MAVLink 2 message ids are 24-bit."""
MAX_INTERVAL_MESSAGE_ID = 0xFFFF
"""MESSAGE_INTERVAL carries the id as uint16."""
MAX_INTERVAL_US = 2**31 - 1
"""MESSAGE_INTERVAL carries the interval as int32 microseconds."""


def _arm_disarm(link: LinkServices, ctx: CommandContext) -> int:
    if ctx.p(1) == 1.0:
        return link.flight.arm()
    if ctx.p(1) == 0.0:
        return link.flight.disarm(ctx.p(2) == FORCE_DISARM_MAGIC)
    raise Refused(DENIED, f"arm/disarm param1 {ctx.p(1)!r} is not 0 or 1")


def _takeoff(link: LinkServices, ctx: CommandContext) -> int:
    height_m = link.flavour.takeoff_height_m(ctx.p(7), ctx.cmd.frame, link.vehicle.home.alt_m)
    return link.flight.take_off(height_m)


def _land(link: LinkServices, ctx: CommandContext) -> int:
    return link.flight.enter(Mode.LAND)


def _return(link: LinkServices, ctx: CommandContext) -> int:
    return link.flight.enter(Mode.RTL)


def _set_mode(link: LinkServices, ctx: CommandContext) -> int:
    p = ctx.p
    mode = link.flavour.decode_mode(p(1), p(2), p(3))
    if mode is None:
        raise Refused(DENIED, f"mode {p(1):g}/{p(2):g}/{p(3):g} not available")
    return link.flight.enter(mode)


def _set_standard_mode(link: LinkServices, ctx: CommandContext) -> int:
    mode = link.flavour.decode_standard_mode(ctx.p(1))
    if mode is None:
        raise Refused(DENIED, f"standard mode {ctx.p(1):g} not available")
    return link.flight.enter(mode)


def _mission_start(link: LinkServices, ctx: CommandContext) -> int:
    first = ctx.p(1)
    if not math.isfinite(first) or first < 0 or first != int(first):
        raise Refused(DENIED, f"mission start item {first!r} invalid")
    if first > 0:
        link.set_current(int(first), False, raise_refusal=True)
    return link.flight.enter(Mode.MISSION)


def _change_speed(link: LinkServices, ctx: CommandContext) -> int:
    return link.flight.change_speed(ctx.p(1), ctx.p(2))


def _pause_continue(link: LinkServices, ctx: CommandContext) -> int:
    if ctx.p(1) == 0.0:
        return link.flight.request(Request.PAUSE)
    if ctx.p(1) == 1.0:
        return link.flight.request(Request.CONTINUE)
    raise Refused(DENIED, f"pause/continue param1 {ctx.p(1)!r} is not 0 or 1")


def _reposition(link: LinkServices, ctx: CommandContext) -> int:
    v, cmd = link.vehicle, ctx.cmd
    if v.phase is not FlightPhase.FLYING:
        raise Refused(TEMPORARILY_REJECTED, f"reposition refused: {v.phase.value}")
    lat, lon = cmd.lat_lon_deg()
    x, y, z = v.position_mm
    if math.isfinite(lat) and math.isfinite(lon):
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise Refused(DENIED, f"position {lat:g}, {lon:g} out of range")
        x, y, _ = v.home.to_model(lat, lon, 0.0)
    elif math.isfinite(lat) != math.isfinite(lon):
        raise Refused(DENIED, "latitude and longitude must both be given or both NaN")
    alt = cmd.p(7)
    if math.isfinite(alt):
        relative = cmd.frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        z = alt * 1e3 if relative else (alt - v.home.alt_m) * 1e3
    elif math.isinf(alt):
        raise Refused(DENIED, "altitude is infinite")
    yaw = cmd.p(4)
    heading = rad_to_steps(normalize_rad(-yaw)) if math.isfinite(yaw) else None
    speed = cmd.p(1)
    bound = speed * 1e3 if math.isfinite(speed) and speed > 0 else None
    return link.flight.go_to(Waypoint(x, y, z, heading, speed_mm_s=bound, tag=FlightTag.GUIDED))


def _set_mission_current(link: LinkServices, ctx: CommandContext) -> int:
    seq, reset = ctx.p(1), ctx.p(2)
    if not (math.isfinite(seq) and seq == int(seq)) or reset not in (0.0, 1.0):
        raise Refused(DENIED, f"set current {seq!r}/{reset!r} invalid")
    link.set_current(int(seq), reset == 1.0, raise_refusal=True)
    return ACCEPTED


def _home_position(link: LinkServices, ctx: CommandContext) -> int:
    ctx.replies.append((ctx.peer, link.telemetry.home_position()))
    return ACCEPTED


def _autopilot_version(link: LinkServices, ctx: CommandContext) -> int:
    ctx.replies.append((ctx.peer, link.telemetry.autopilot_version()))
    return ACCEPTED


def _protocol_version(link: LinkServices, ctx: CommandContext) -> int:
    ctx.replies.append((ctx.peer, ProtocolVersion()))
    return ACCEPTED


def _message_id(value: float, limit: int = MAX_MESSAGE_ID) -> int:
    """A message id parameter as an int, refused (DENIED) unless an integer in 0..``limit``."""
    if not (math.isfinite(value) and value == int(value) and 0 <= value <= limit):
        raise Refused(DENIED, f"message id {value!r} is not an integer in 0..{limit}")
    return int(value)


def _request_message(link: LinkServices, ctx: CommandContext) -> int:
    msg = link.requested_message(_message_id(ctx.p(1)))
    if msg is None:
        return UNSUPPORTED
    ctx.replies.append((None if ctx.p(7) == 2.0 else ctx.peer, msg))
    return ACCEPTED


def _set_message_interval(link: LinkServices, ctx: CommandContext) -> int:
    msg_id, interval = _message_id(ctx.p(1), MAX_INTERVAL_MESSAGE_ID), ctx.p(2)
    if not (math.isfinite(interval) and (interval in (-1.0, 0.0) or 0 < interval <= MAX_INTERVAL_US)):
        raise Refused(DENIED, f"message interval {interval!r} us is not -1, 0 or in (0, {MAX_INTERVAL_US}]")
    if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
        raise Refused(DENIED, "HEARTBEAT is always 1 Hz")
    return ACCEPTED if ctx.state.streams.set_interval(msg_id, interval, ctx.now) else UNSUPPORTED


def _get_message_interval(link: LinkServices, ctx: CommandContext) -> int:
    msg_id = _message_id(ctx.p(1), MAX_INTERVAL_MESSAGE_ID)
    ctx.replies.append((ctx.peer, mav.MAVLink_message_interval_message(msg_id, ctx.state.streams.interval_us(msg_id))))
    return ACCEPTED


def _inject_failure(link: LinkServices, ctx: CommandContext) -> int:
    """MAV_CMD_INJECT_FAILURE: param1 failure unit, param2 failure type, param3 instance (PX4's values)."""
    injection = link.failure_injection
    if not injection.enabled:
        raise Refused(DENIED, f"Failure injection disabled ({ENABLE_PARAM} 0)")
    unit, kind, instance = ctx.p(1), ctx.p(2), ctx.p(3)
    if not all(math.isfinite(p) for p in (unit, kind, instance)):
        raise Refused(UNSUPPORTED, f"Failure injection: {unit!r}/{kind!r}/{instance!r} are not numbers")
    try:
        request = from_px4(int(unit), int(kind), int(instance))
    except UnsupportedFailure as exc:
        raise Refused(UNSUPPORTED, f"Failure injection: {exc}") from None
    vehicle = link.vehicle
    if request.failure is None:
        vehicle.clear_failure(request.unit, request.instance)
    elif request.unit is FailureUnit.GROUND_LINK:
        injection.pending.append(request.failure)
    else:
        vehicle.inject_failure(request.failure)
    return ACCEPTED


COMMAND_HANDLERS: dict[int, CommandHandler] = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    mav.MAV_CMD_NAV_TAKEOFF: _takeoff,
    mav.MAV_CMD_NAV_LAND: _land,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: _return,
    mav.MAV_CMD_DO_SET_MODE: _set_mode,
    mav.MAV_CMD_DO_SET_STANDARD_MODE: _set_standard_mode,
    mav.MAV_CMD_MISSION_START: _mission_start,
    mav.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    mav.MAV_CMD_DO_PAUSE_CONTINUE: _pause_continue,
    mav.MAV_CMD_DO_REPOSITION: _reposition,
    mav.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
    mav.MAV_CMD_GET_HOME_POSITION: _home_position,
    mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _autopilot_version,
    mav.MAV_CMD_REQUEST_PROTOCOL_VERSION: _protocol_version,
    mav.MAV_CMD_REQUEST_MESSAGE: _request_message,
    mav.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    mav.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    mav.MAV_CMD_INJECT_FAILURE: _inject_failure,
}
"""MAV_CMD -> handler: every command the vehicle executes."""
