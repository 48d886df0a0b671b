"""The vehicle behind MAVLink, sans IO: messages from ground stations in, messages to them out.

:class:`VehicleLink` is the glue between the microservices and the
:class:`~sitl.core.vehicle.Vehicle`: it keeps the peers (every ground station it
has heard valid MAVLink from, plus the ones configured to be told from the
start), the flight mode, the mission (:mod:`~protocol.mavlink.mission` for
the transfers, :mod:`~protocol.mavlink.executor` for the flight), the
parameters, the command protocol and each peer's telemetry schedule. It is
driven by the transport in the simulation thread -- :meth:`receive` for each
message, :meth:`before_step` and :meth:`after_step` around each vehicle
step, :meth:`service` between steps -- and everything it wants to send is
collected by :meth:`take_output` as ``(peer, message)`` pairs, ``peer``
None meaning every peer. ``now`` is always wall time (seconds): protocol
timeouts and telemetry rates never depend on the speed-up.

Modes (see :class:`~protocol.mavlink.flavour.Mode`) map to vehicle calls:
hold sets the DSP's hover flag (a paused mission keeps its place); mission
feeds the stored mission; take-off, land and return use the vehicle's
take-off and landing; guided (DO_REPOSITION) flies to one point. A landing
cannot be aborted (the DSP has no such command): while landing, only hold
(pause the descent), land and return are accepted. The heartbeat always
reports the mode the vehicle is in, including the automatic changes (after
a take-off PX4 holds, ArduPilot stays guided).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

from sitl.core.errors import DspError, describe
from sitl.core.events import (ArmingChanged, ErrorInjected, Event, PhaseChanged, WaypointReached)
from sitl.core.vehicle import FlightPhase, Vehicle, Waypoint
from model.units import normalize_rad, rad_to_steps

from . import commands as cmds
from .dialect import MAV_COMP_ID_AUTOPILOT1, MAVLINK_MSG_ID_PROTOCOL_VERSION, ProtocolVersion
from .dialect import mavlink as mav
from .executor import ARRIVED_MM, MissionExecutor, check_item
from .flavour import Flavour, Mode
from .mission import MissionItem, MissionService
from .params import make_param_table
from .streams import StreamScheduler
from .telemetry import TelemetryBuilder

__all__ = ["VehicleLink", "PeerState", "PEER_TIMEOUT_S", "MAX_PEERS", "FORCE_DISARM_MAGIC"]

log = logging.getLogger("sitl.mavlink")

PEER_TIMEOUT_S = 60.0
"""A ground station heard from (not configured) is dropped after this long without valid MAVLink."""
MAX_PEERS = 32
"""The most peers at once; a new one evicts the longest-silent ground station that was not configured."""
FORCE_DISARM_MAGIC = 21196.0
"""COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4 and ArduPilot)."""

ACCEPTED = mav.MAV_RESULT_ACCEPTED
DENIED = mav.MAV_RESULT_DENIED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED

_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_ERR_FILE_NOT_FOUND = 10
_FTP_FILE_OPS = {3, 4, 6, 7, 8, 10, 11, 12, 13, 14, 15}  # list, open, create, write, remove, ..., burst read

_GUIDED_TAG = "guided"
_RTL_TAG = "rtl"
_TARGETED = {"COMMAND_LONG", "COMMAND_INT", "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT",
             "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK",
             "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ",
             "PARAM_SET", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL"}


class Refused(Exception):
    """A command refused: its MAV_RESULT and the reason told to the ground station."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


@dataclass
class PeerState:
    """One ground station: its telemetry schedule and when it was last heard."""

    peer: object
    announced: bool
    streams: StreamScheduler
    last_heard: float
    heard: bool = False


class VehicleLink:
    """MAVLink front-end of one vehicle (simulation thread only)."""

    def __init__(self, vehicle: Vehicle, flavour: Flavour, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self.vehicle = vehicle
        self.flavour = flavour
        self.system_id = vehicle.robot_id
        self.telemetry = TelemetryBuilder(vehicle, flavour)
        self.executor = MissionExecutor(vehicle, flavour)
        self.missions = MissionService(
            lambda item, count: check_item(item, count, vehicle, flavour), self._mission_replaced,
            lambda: self.executor.current, self.telemetry.statustext,
            self._home_item if flavour.mission_home_slot else None)
        self.params = make_param_table(flavour)
        self.dedup = cmds.CommandDeduplicator()
        self.peers: dict[object, PeerState] = {}
        self.mode = flavour.initial_mode
        self._out: list[tuple[object, object]] = []
        self._pending: Mode | None = None  # a landing or return asked for during the take-off
        self._rtl_land_due = False
        self._takeoff_by_command = False
        self._paused_from: Mode | None = None
        self._next_expiry = now + 1.0
        self._last_mission_current: tuple | None = None
        self.received = 0
        self.ignored = 0

    # -- peers -----------------------------------------------------------------------------
    def add_peer(self, peer, now: float, announced: bool = False) -> PeerState:
        """A ground station to send to: ``announced`` ones (configured) get telemetry before they speak."""
        state = self.peers.get(peer)
        if state is None:
            if len(self.peers) >= MAX_PEERS:
                silent = [p for p in self.peers.values() if not p.announced]
                if silent:
                    self.remove_peer(min(silent, key=lambda p: p.last_heard).peer)
            state = self.peers[peer] = PeerState(peer, announced, StreamScheduler(now), now)
            log.info("MAVLink peer %s %s", peer, "configured" if announced else "heard")
        return state

    def remove_peer(self, peer) -> None:
        if self.peers.pop(peer, None) is not None:
            self.missions.forget_peer(peer)
            self.dedup.forget_peer(peer)
            log.info("MAVLink peer %s gone", peer)

    def _expire_peers(self, now: float) -> None:
        for state in list(self.peers.values()):
            if not state.announced and now - state.last_heard > PEER_TIMEOUT_S:
                self.remove_peer(state.peer)

    # -- output ----------------------------------------------------------------------------
    def _send(self, peer, msg) -> None:
        self._out.append((peer, msg))

    def _broadcast(self, msg) -> None:
        self._out.append((None, msg))

    def _text(self, severity: int, text: str, peer=None) -> None:
        self._out.append((peer, self.telemetry.statustext(severity, text)))

    def take_output(self) -> list[tuple[object, object]]:
        """What to send since the last call: ``(peer, message)``, peer None for every peer."""
        out, self._out = self._out, []
        return out

    # -- input -----------------------------------------------------------------------------
    def receive(self, peer, msg, now: float) -> None:
        """Handle one valid message from ``peer`` (never raises for anything the peer sent)."""
        state = self.add_peer(peer, now)
        state.last_heard = now
        state.heard = True
        self.received += 1
        kind = msg.get_type()
        if kind in _TARGETED:
            target = getattr(msg, "target_system", 0)
            component = getattr(msg, "target_component", 0)
            if target not in (0, self.system_id) or component not in (0, MAV_COMP_ID_AUTOPILOT1):
                self.ignored += 1
                return
        try:
            self._dispatch(peer, state, kind, msg, now)
        except Exception:  # a bug must not take the simulator down; the peer sees no answer
            log.exception("MAVLink %s from %s failed", kind, peer)

    def _dispatch(self, peer, state: PeerState, kind: str, msg, now: float) -> None:
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(peer, state, cmds.Command.from_message(msg), now)
        elif kind.startswith("MISSION_"):
            if kind == "MISSION_SET_CURRENT":
                self._set_current(msg.seq, False, peer)
            elif kind not in ("MISSION_CURRENT", "MISSION_ITEM_REACHED"):
                for out_peer, out in self.missions.handle(peer, msg, now):
                    self._send(out_peer, out)
        elif kind == "PARAM_REQUEST_LIST":
            for value in self.params.all_values(self.vehicle):
                self._send(peer, value)
        elif kind == "PARAM_REQUEST_READ":
            i = self.params.lookup(msg.param_id, msg.param_index)
            if i is not None:
                self._send(peer, self.params.value_message(self.vehicle, i))
        elif kind == "PARAM_SET":
            i, reason = self.params.set(self.vehicle, msg.param_id, msg.param_value)
            if i is None:
                self._text(mav.MAV_SEVERITY_WARNING, reason, peer)
                return
            if reason is not None:
                self._text(mav.MAV_SEVERITY_WARNING, reason[:50], peer)
                self._send(peer, self.params.value_message(self.vehicle, i))
            else:
                self._broadcast(self.params.value_message(self.vehicle, i))
        elif kind == "SET_MODE":
            if msg.target_system not in (0, self.system_id):
                return
            mode = self.flavour.decode_custom_mode(msg.base_mode, msg.custom_mode)
            result = self._enter_checked(mode, peer)
            if self.flavour.ack_set_mode_message:
                self._send(peer, mav.MAVLink_command_ack_message(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                                                 msg.get_srcSystem(), msg.get_srcComponent()))
        elif kind == "REQUEST_DATA_STREAM":
            rate = msg.req_message_rate
            state.streams.request_data_stream(msg.req_stream_id, rate, bool(msg.start_stop), now)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self._send(peer, mav.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))
        elif kind == "PING":
            if msg.target_system == 0:
                self._send(peer, mav.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                          msg.get_srcComponent()))
        elif kind == "FILE_TRANSFER_PROTOCOL":
            self._ftp_nak(peer, msg)

    # -- commands ---------------------------------------------------------------------------
    def _command(self, peer, state: PeerState, cmd: cmds.Command, now: float) -> None:
        result = self.dedup.retry_result(peer, cmd, now)
        if result is not None:
            self._send(peer, cmds.ack(cmd, result))
            return
        after: list = []
        try:
            result = self._execute(peer, state, cmd, now, after)
        except Refused as exc:
            result = exc.result
            self._text(mav.MAV_SEVERITY_WARNING, exc.reason[:50], peer)
        except DspError as exc:
            result = DENIED
            self._text(mav.MAV_SEVERITY_WARNING, exc.reason[:50], peer)
        except Exception:
            log.exception("MAVLink command %d failed", cmd.command)
            result = FAILED
            after = []
        self._send(peer, cmds.ack(cmd, result))
        for out_peer, out in after:
            self._send(out_peer, out)
        if result == ACCEPTED:
            self.dedup.remember(peer, cmd, result, now)

    def _execute(self, peer, state: PeerState, cmd: cmds.Command, now: float, after: list) -> int:
        c = cmd.command
        p = cmd.p
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p(1) == 1.0:
                return self._arm()
            if p(1) == 0.0:
                return self._disarm(p(2) == FORCE_DISARM_MAGIC)
            raise Refused(DENIED, f"arm/disarm param1 {p(1)!r} is not 0 or 1")
        if c == mav.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff_command(cmd)
        if c == mav.MAV_CMD_NAV_LAND:
            return self._enter(Mode.LAND)
        if c == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._enter(Mode.RTL)
        if c == mav.MAV_CMD_DO_SET_MODE:
            mode = self.flavour.decode_mode(p(1), p(2), p(3))
            if mode is None:
                raise Refused(DENIED, f"mode {p(1):g}/{p(2):g}/{p(3):g} not available")
            return self._enter(mode)
        if c == mav.MAV_CMD_DO_SET_STANDARD_MODE:
            mode = self.flavour.decode_standard_mode(p(1))
            if mode is None:
                raise Refused(DENIED, f"standard mode {p(1):g} not available")
            return self._enter(mode)
        if c == mav.MAV_CMD_MISSION_START:
            first = p(1)
            if not math.isfinite(first) or first < 0 or first != int(first):
                raise Refused(DENIED, f"mission start item {first!r} invalid")
            if first > 0:
                self._set_current(int(first), False, peer, raise_refusal=True)
            return self._enter(Mode.MISSION)
        if c == mav.MAV_CMD_DO_CHANGE_SPEED:
            return self._change_speed(p(1), p(2))
        if c == mav.MAV_CMD_DO_PAUSE_CONTINUE:
            if p(1) == 0.0:
                if self.mode is not Mode.HOLD:
                    self._paused_from = self.mode
                return self._enter(Mode.HOLD)
            if p(1) == 1.0:
                if self.mode is Mode.HOLD and self._paused_from is not None:
                    resume, self._paused_from = self._paused_from, None
                    return self._enter(resume)
                return ACCEPTED
            raise Refused(DENIED, f"pause/continue param1 {p(1)!r} is not 0 or 1")
        if c == mav.MAV_CMD_DO_REPOSITION:
            return self._reposition(cmd)
        if c == mav.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq, reset = p(1), p(2)
            if not (math.isfinite(seq) and seq == int(seq)) or reset not in (0.0, 1.0):
                raise Refused(DENIED, f"set current {seq!r}/{reset!r} invalid")
            self._set_current(int(seq), reset == 1.0, peer, raise_refusal=True)
            return ACCEPTED
        if c == mav.MAV_CMD_GET_HOME_POSITION:
            after.append((peer, self.telemetry.home_position()))
            return ACCEPTED
        if c == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after.append((peer, self.telemetry.autopilot_version()))
            return ACCEPTED
        if c == mav.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            after.append((peer, ProtocolVersion()))
            return ACCEPTED
        if c == mav.MAV_CMD_REQUEST_MESSAGE:
            msg = self._requested_message(p(1), state)
            if msg is None:
                return UNSUPPORTED
            after.append((None if p(7) == 2.0 else peer, msg))
            return ACCEPTED
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval = p(1), p(2)
            if not (math.isfinite(msg_id) and math.isfinite(interval)) or interval < -1:
                raise Refused(DENIED, f"message interval {msg_id!r}/{interval!r} invalid")
            if int(msg_id) == mav.MAVLINK_MSG_ID_HEARTBEAT:
                raise Refused(DENIED, "HEARTBEAT is always 1 Hz")
            return ACCEPTED if state.streams.set_interval(int(msg_id), interval, now) else UNSUPPORTED
        if c == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not math.isfinite(p(1)):
                raise Refused(DENIED, "message id is not a number")
            msg_id = int(p(1))
            after.append((peer, mav.MAVLink_message_interval_message(msg_id, state.streams.interval_us(msg_id))))
            return ACCEPTED
        return UNSUPPORTED

    def _requested_message(self, msg_id: float, state: PeerState):
        if not math.isfinite(msg_id):
            return None
        msg_id = int(msg_id)
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.telemetry.autopilot_version()
        if msg_id == MAVLINK_MSG_ID_PROTOCOL_VERSION:
            return ProtocolVersion()
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return self.telemetry.heartbeat(self.mode)
        if msg_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        if msg_id == mav.MAVLINK_MSG_ID_HOME_POSITION:
            return self.telemetry.home_position()
        if msg_id == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return None
        return self._build(msg_id, self.telemetry.snapshot())

    # -- arming and take-off -----------------------------------------------------------------
    def _arm(self) -> int:
        v = self.vehicle
        if v.armed:
            return ACCEPTED
        if v.phase is not FlightPhase.LANDED:
            raise Refused(DENIED, "cannot arm: not on the ground")
        v.arm()
        if self.mode is Mode.TAKEOFF:
            self._take_off(None)
        return ACCEPTED

    def _disarm(self, force: bool) -> int:
        v = self.vehicle
        if not v.armed:
            return ACCEPTED
        if v.phase is not FlightPhase.LANDED:
            if not force:
                raise Refused(DENIED, "cannot disarm in the air: land first (or force)")
            self._leave_mission()
            self._pending = None
        v.disarm(force)
        return ACCEPTED

    def _takeoff_command(self, cmd: cmds.Command) -> int:
        v = self.vehicle
        if v.phase is not FlightPhase.LANDED:
            raise Refused(DENIED, f"take-off refused: {v.phase.value}")
        if self.flavour.takeoff_needs_guided_and_armed:
            if not v.armed:
                raise Refused(TEMPORARILY_REJECTED, "Takeoff: arm first")
            if self.mode is not Mode.GUIDED:
                raise Refused(TEMPORARILY_REJECTED, "Takeoff: switch to GUIDED first")
        height_m = self.flavour.takeoff_height_m(cmd.p(7), cmd.frame, v.home.alt_m)
        if height_m is not None:
            limit = v.config.max_altitude_m
            if not 0 < height_m <= limit:
                raise Refused(DENIED, f"take-off altitude {height_m:g} m outside (0, {limit:g}]")
        self._leave_mission()
        if self.mode is not Mode.GUIDED or not self.flavour.takeoff_needs_guided_and_armed:
            self._set_mode(Mode.TAKEOFF)
        self._take_off(None if height_m is None else height_m * 1e3)
        return ACCEPTED

    def _take_off(self, height_mm: float | None) -> None:
        v = self.vehicle
        if v.hover:
            v.set_hover(False)
        self._clear_buffer()
        v.take_off(height_mm)
        self._takeoff_by_command = True

    # -- modes ------------------------------------------------------------------------------
    def _set_mode(self, mode: Mode) -> None:
        if mode is not self.mode:
            log.info("mode %s -> %s", self.mode.value, mode.value)
            self.mode = mode

    def _enter_checked(self, mode: Mode | None, peer) -> int:
        if mode is None:
            self._text(mav.MAV_SEVERITY_WARNING, "Mode not available", peer)
            return DENIED
        try:
            return self._enter(mode)
        except Refused as exc:
            self._text(mav.MAV_SEVERITY_WARNING, exc.reason[:50], peer)
            return exc.result
        except DspError as exc:
            self._text(mav.MAV_SEVERITY_WARNING, exc.reason[:50], peer)
            return DENIED

    def _enter(self, mode: Mode) -> int:
        """Switch to ``mode`` (raises Refused if impossible now)."""
        v = self.vehicle
        phase = v.phase
        if mode is Mode.HOLD:
            if self.mode is Mode.MISSION:
                self.executor.pause()
            self._pending = None
            self._rtl_land_due = False
            if phase is not FlightPhase.LANDED:
                v.set_hover(True)
            self._set_mode(Mode.HOLD)
            return ACCEPTED
        if phase is FlightPhase.LANDING and mode not in (Mode.LAND, Mode.RTL):
            raise Refused(DENIED, "landing: it cannot be aborted")
        self._paused_from = None
        if mode is Mode.MISSION:
            if not self.executor.flyable:
                raise Refused(DENIED, "no mission to fly")
            if (phase is FlightPhase.LANDED and self.flavour.mission_needs_takeoff_item
                    and not self.executor.first_nav_is_takeoff()):
                raise Refused(DENIED, "Auto: Missing Takeoff Cmd")
            self._pending = None
            self._release_buffer_for_mission()
            if v.hover:
                v.set_hover(False)
            self._set_mode(Mode.MISSION)
            self.executor.start()
            return ACCEPTED
        if mode is Mode.TAKEOFF:
            if phase is not FlightPhase.LANDED:
                raise Refused(DENIED, f"take-off mode refused: {phase.value}")
            self._leave_mission()
            self._set_mode(Mode.TAKEOFF)
            if v.armed:
                self._take_off(None)
            return ACCEPTED
        if mode is Mode.LAND:
            self._leave_mission()
            self._rtl_land_due = False
            if v.hover:
                v.set_hover(False)
            self._set_mode(Mode.LAND)
            if phase is FlightPhase.FLYING:
                v.land()
            elif phase is FlightPhase.TAKING_OFF:
                self._pending = Mode.LAND
            return ACCEPTED
        if mode is Mode.RTL:
            if phase is FlightPhase.LANDED:
                raise Refused(DENIED, "return refused: not flying")
            self._leave_mission()
            if v.hover:
                v.set_hover(False)
            self._set_mode(Mode.RTL)
            if phase is FlightPhase.FLYING:
                self._start_rtl()
            elif phase is FlightPhase.TAKING_OFF:
                self._pending = Mode.RTL
            return ACCEPTED
        # GUIDED: hover where it is, or go on to the point a paused reposition was flying to
        self._leave_mission()
        self._pending = None
        self._rtl_land_due = False
        if phase is FlightPhase.FLYING and self._buffer_has(lambda t: t != _GUIDED_TAG):
            self._clear_buffer()
        if v.hover:
            v.set_hover(False)
        self._set_mode(Mode.GUIDED)
        return ACCEPTED

    def _leave_mission(self) -> None:
        if self.executor.running or self.mode is Mode.MISSION or self._buffer_has(lambda t: t not in (
                _GUIDED_TAG, _RTL_TAG)):
            self.executor.suspend()

    def _buffer_has(self, predicate) -> bool:
        v = self.vehicle
        tags = ([v.active.tag] if v.active is not None else []) + [wp.tag for wp in v.buffer]
        return any(predicate(t) for t in tags)

    def _clear_buffer(self) -> None:
        v = self.vehicle
        if v.active is not None or v.buffer:
            self.executor.suspend()
            v.clear_waypoints()

    def _release_buffer_for_mission(self) -> None:
        if self._buffer_has(lambda t: t in (_GUIDED_TAG, _RTL_TAG)):
            self.vehicle.clear_waypoints()

    def _start_rtl(self) -> None:
        v = self.vehicle
        self._clear_buffer()
        x, y, z = v.airframe.outputs()[:3]
        if math.hypot(x, y) <= ARRIVED_MM:
            v.land()
            return
        v.push_waypoint(Waypoint(0.0, 0.0, max(z, 0.0), None, tag=_RTL_TAG))
        self._rtl_land_due = False

    def _change_speed(self, speed_type: float, speed: float) -> int:
        if speed_type not in (0.0, 1.0):
            raise Refused(DENIED, f"speed type {speed_type!r}: only air or ground speed")
        if speed == -1.0:
            return ACCEPTED
        v = self.vehicle
        if speed == -2.0:
            v.set_waypoint_speed(v.config.default_speed_mm_s)
            bound = None
        elif math.isfinite(speed) and speed > 0:
            mm_s = int(round(speed * 1e3))
            if mm_s < 1:
                raise Refused(DENIED, f"speed {speed!r} m/s too small")
            v.set_waypoint_speed(mm_s)
            bound = float(mm_s)
        else:
            raise Refused(DENIED, f"speed {speed!r} m/s is not > 0, -1 or -2")
        if self.mode is Mode.MISSION or self.executor.running:
            self.executor.change_speed(bound)
        return ACCEPTED

    def _reposition(self, cmd: cmds.Command) -> int:
        v = self.vehicle
        if v.phase is not FlightPhase.FLYING:
            raise Refused(TEMPORARILY_REJECTED, f"reposition refused: {v.phase.value}")
        lat, lon = cmd.lat_lon_deg()
        x, y, z = v.airframe.outputs()[:3]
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
        wp = Waypoint(x, y, z, heading, speed_mm_s=bound, tag=_GUIDED_TAG)
        # the vehicle's own checks (range, altitude) before anything changes
        limit_alt, limit_dist = v.config.max_altitude_m * 1e3, v.config.max_distance_m * 1e3
        if not 0 <= z <= limit_alt:
            raise Refused(DENIED, f"altitude {z / 1e3:g} m outside 0..{limit_alt / 1e3:g} m")
        if math.hypot(x, y) > limit_dist:
            raise Refused(DENIED, f"more than {limit_dist / 1e3:g} m from home")
        self._enter(Mode.GUIDED)
        self._clear_buffer()
        v.push_waypoint(wp)
        return ACCEPTED

    def _set_current(self, seq: int, reset: bool, peer, raise_refusal: bool = False) -> None:
        if self.flavour.mission_home_slot and seq == 0 and len(self.executor.items) > 1:
            seq = 1  # ArduPilot: item 0 is home; asking for it starts the mission
        reason = self.executor.set_current(seq, reset)
        if reason is not None:
            if raise_refusal:
                raise Refused(FAILED, reason)
            self._text(mav.MAV_SEVERITY_WARNING, reason[:50], None)
            return
        self._broadcast(self._mission_current())

    def _mission_replaced(self, items: tuple) -> None:
        """An upload completed (or a clear): the executor loads it; a running mission restarts on it."""
        was_running = self.mode is Mode.MISSION
        self.executor.load(items)
        if was_running and self.executor.flyable and self.vehicle.phase is not FlightPhase.LANDING:
            self.executor.start()
        self._broadcast(self._mission_current())

    def _home_item(self) -> MissionItem:
        home = self.vehicle.home
        return MissionItem(0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                           int(round(home.lat_deg * 1e7)), int(round(home.lon_deg * 1e7)), float(home.alt_m))

    def _mission_current(self):
        ex = self.executor
        seq = ex.current if ex.flyable else 0
        return self.telemetry.mission_current(seq, ex.total, ex.state, self.mode is Mode.MISSION)

    def _ftp_nak(self, peer, msg) -> None:
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq = payload[0] | payload[1] << 8
        session, opcode = payload[2], payload[3]
        error = _FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_FILE_OPS else _FTP_ERR_UNKNOWN_COMMAND
        reply = bytearray(251)
        reply[0], reply[1] = (seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF
        reply[2], reply[3], reply[4], reply[5] = session, _FTP_NAK, 1, opcode
        reply[12] = error
        self._send(peer, mav.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                                    list(reply)))

    # -- the step ---------------------------------------------------------------------------
    def before_step(self, now: float) -> None:
        """Apply what is due before the vehicle steps: deferred landings, the mission feed."""
        v = self.vehicle
        if v.phase is FlightPhase.FLYING:
            if self._pending is Mode.LAND:
                self._pending = None
                self._guard(v.land)
            elif self._pending is Mode.RTL:
                self._pending = None
                self._guard(self._start_rtl)
            if self._rtl_land_due:
                self._rtl_land_due = False
                if v.hover:
                    v.set_hover(False)
                self._guard(v.land)
        if self.mode is Mode.MISSION and not v.hover:
            self.executor.pump()
        self._executor_notices()

    def _guard(self, fn) -> None:
        try:
            fn()
        except DspError as exc:
            self._text(mav.MAV_SEVERITY_ERROR, exc.reason[:50])

    def service(self, now: float) -> None:
        """Between steps: protocol timers (mission re-requests)."""
        for peer, msg in self.missions.poll(now):
            self._send(peer, msg)

    def after_step(self, events: list[Event], now: float) -> None:
        """React to the step's events and send the telemetry that is due."""
        if events:
            self.executor.on_events(events)
            for e in events:
                self._event(e)
            self._executor_notices()
        self.service(now)
        snap = None
        for state in self.peers.values():
            due = state.streams.due(now)
            if not due:
                continue
            if snap is None:
                snap = self.telemetry.snapshot()
            for msg_id in due:
                msg = self._build(msg_id, snap)
                if msg is not None:
                    self._send(state.peer, msg)
        if now >= self._next_expiry:
            self._next_expiry = now + 1.0
            self._expire_peers(now)

    def _event(self, e: Event) -> None:
        if isinstance(e, PhaseChanged):
            if e.new == FlightPhase.FLYING.value:
                if self._takeoff_by_command:
                    self._takeoff_by_command = False
                    if self.mode is Mode.TAKEOFF:
                        self._set_mode(self.flavour.after_takeoff)
                        if self.mode is Mode.HOLD:
                            self.vehicle.set_hover(True)
                self._text(mav.MAV_SEVERITY_INFO, "Takeoff complete")
            elif e.new == FlightPhase.LANDED.value:
                self._takeoff_by_command = False
                self._text(mav.MAV_SEVERITY_INFO, "Landed")
            elif e.new == FlightPhase.LANDING.value:
                self._text(mav.MAV_SEVERITY_INFO, "Landing")
        elif isinstance(e, WaypointReached):
            if e.waypoint.tag == _RTL_TAG:
                self._rtl_land_due = True
        elif isinstance(e, ArmingChanged):
            self._text(mav.MAV_SEVERITY_INFO, "Armed" if e.armed else "Disarmed")
        elif isinstance(e, ErrorInjected):
            self._text(mav.MAV_SEVERITY_ERROR,
                       f"DSP error {e.code} (detail {e.detail}): {describe(e.code)}"[:50])

    def _executor_notices(self) -> None:
        for notice in self.executor.take_notices():
            kind = notice[0]
            if kind == "reached":
                self._broadcast(mav.MAVLink_mission_item_reached_message(notice[1]))
            elif kind == "current":
                self._broadcast(self._mission_current())
            elif kind == "text":
                self._text(notice[1], notice[2])

    def _build(self, msg_id: int, snap):
        t = self.telemetry
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return t.heartbeat(self.mode)
        if msg_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        builder = _BUILDERS.get(msg_id)
        return None if builder is None else builder(t, snap)


_BUILDERS = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: TelemetryBuilder.sys_status,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: TelemetryBuilder.extended_sys_state,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: TelemetryBuilder.global_position_int,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: TelemetryBuilder.local_position_ned,
    mav.MAVLINK_MSG_ID_ATTITUDE: TelemetryBuilder.attitude,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: TelemetryBuilder.gps_raw_int,
    mav.MAVLINK_MSG_ID_VFR_HUD: TelemetryBuilder.vfr_hud,
    mav.MAVLINK_MSG_ID_HOME_POSITION: TelemetryBuilder.home_position,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: TelemetryBuilder.battery_status,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: TelemetryBuilder.servo_output_raw,
}
