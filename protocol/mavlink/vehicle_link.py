"""The vehicle behind MAVLink, sans IO: messages from ground stations in, messages to them out.

:class:`VehicleLink` is the front door of one vehicle. It routes each valid
message by type (:data:`VehicleLink.MESSAGE_HANDLERS`) to the microservice
that owns it -- the peer table (:mod:`~protocol.mavlink.peers`), the
command table (:mod:`~protocol.mavlink.command_table`), the modes and the
vehicle calls behind them (:mod:`~protocol.mavlink.flight`, with the mode
machine of :mod:`~protocol.mavlink.modes` and the mission executor), the
mission transfers (:mod:`~protocol.mavlink.mission`), the parameters
(:mod:`~protocol.mavlink.params`), FTP (:mod:`~protocol.mavlink.ftp`) -- and
sends each peer its telemetry (:mod:`~protocol.mavlink.telemetry`).

It is driven by the transport in the simulation thread -- :meth:`receive`
for each message, :meth:`before_step` and :meth:`after_step` around each
vehicle step, :meth:`service` between steps -- and reads no clock: ``now``
(wall time, seconds, monotonic) is passed into every call, so protocol
timeouts and telemetry rates never depend on the speed-up and tests run on
a clock of their own. Everything it wants to send is collected by
:meth:`take_output` as ``(peer, message)`` pairs, ``peer`` None meaning
every peer.
"""

from __future__ import annotations

import logging

from sitl.core.errors import DspError
from sitl.core.events import Event
from sitl.core.vehicle import FlightPhase, Vehicle

from . import commands as cmds
from . import ftp
from .command_table import COMMAND_HANDLERS, CommandContext
from .commands import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Refused
from .dialect import MAV_COMP_ID_AUTOPILOT1, MAVLINK_MSG_ID_PROTOCOL_VERSION, ProtocolVersion
from .dialect import mavlink as mav
from .flavour import Flavour, Mode
from .flight import Flight
from .mission import MissionItem, MissionService
from .mission_items import CurrentChanged, ItemReached, Text, check_item
from .params import make_param_table
from .peers import PeerState, PeerTable
from .telemetry import TelemetryBuilder

__all__ = ["VehicleLink"]

log = logging.getLogger("sitl.mavlink")

_TARGETED = {"COMMAND_LONG", "COMMAND_INT", "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT",
             "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK",
             "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ",
             "PARAM_SET", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL"}
"""Messages with target_system/target_component: ignored unless addressed to this vehicle (or broadcast)."""

_MISSION_PROTOCOL = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST",
                               "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK", "MISSION_CLEAR_ALL"})


class VehicleLink:
    """MAVLink front-end of one vehicle (simulation thread only); its system id is the vehicle's robot id."""

    def __init__(self, vehicle: Vehicle, flavour: Flavour, now: float) -> None:
        self.vehicle = vehicle
        self.flavour = flavour
        self.system_id = vehicle.robot_id
        self.telemetry = TelemetryBuilder(vehicle, flavour)
        self.flight = Flight(vehicle, flavour)
        self.executor = self.flight.executor
        self.missions = MissionService(
            lambda item, count: check_item(item, count, vehicle, flavour), self._mission_replaced,
            lambda: self.executor.current, self.telemetry.statustext,
            self._home_item if flavour.mission_home_slot else None)
        self.params = make_param_table(flavour)
        self.dedup = cmds.CommandDeduplicator()
        self.peers = PeerTable(self._forget_peer)
        self.commands = dict(COMMAND_HANDLERS)
        """MAV_CMD -> handler of this link (see :mod:`~protocol.mavlink.command_table`)."""
        self._out: list[tuple[object, object]] = []
        self._next_expiry = now + 1.0
        self.received = 0
        self.ignored = 0

    @property
    def mode(self) -> Mode:
        return self.flight.mode

    # -- peers -----------------------------------------------------------------------------
    def add_peer(self, peer, now: float, announced: bool = False) -> PeerState:
        """A ground station to send to: ``announced`` ones (configured) get telemetry before they speak."""
        return self.peers.add(peer, now, announced)

    def remove_peer(self, peer) -> None:
        self.peers.remove(peer)

    def _forget_peer(self, peer) -> None:
        self.missions.forget_peer(peer)
        self.dedup.forget_peer(peer)

    # -- output ----------------------------------------------------------------------------
    def _send(self, peer, msg) -> None:
        self._out.append((peer, msg))

    def _text(self, severity: int, text: str, peer=None) -> None:
        self._out.append((peer, self.telemetry.statustext(severity, text)))

    def take_output(self) -> list[tuple[object, object]]:
        """What to send since the last call: ``(peer, message)``, peer None for every peer."""
        out, self._out = self._out, []
        return out

    # -- input -----------------------------------------------------------------------------
    def receive(self, peer, msg, now: float) -> None:
        """Handle one valid message from ``peer`` (never raises for anything the peer sent)."""
        state = self.peers.heard(peer, now)
        self.received += 1
        kind = msg.get_type()
        if kind in _TARGETED:
            target = getattr(msg, "target_system", 0)
            component = getattr(msg, "target_component", 0)
            if target not in (0, self.system_id) or component not in (0, MAV_COMP_ID_AUTOPILOT1):
                self.ignored += 1
                return
        handler = self.MESSAGE_HANDLERS.get(kind)
        if handler is None:
            return
        try:
            handler(self, peer, state, msg, now)
        except Exception:  # a bug must not take the simulator down; the peer sees no answer
            log.exception("MAVLink %s from %s failed", kind, peer)
        self._flight_notices()

    def _on_command(self, peer, state: PeerState, msg, now: float) -> None:
        cmd = cmds.Command.from_message(msg)
        result = self.dedup.retry_result(peer, cmd, now)
        if result is not None:
            self._send(peer, cmds.ack(cmd, result))
            return
        ctx = CommandContext(peer, state, cmd, now)
        handler = self.commands.get(cmd.command)
        try:
            result = UNSUPPORTED if handler is None else handler(self, ctx)
        except (Refused, DspError) as exc:
            result = exc.result if isinstance(exc, Refused) else DENIED
            self._text(mav.MAV_SEVERITY_WARNING, exc.reason, peer)
            ctx.replies.clear()
        except Exception:
            log.exception("MAVLink command %d failed", cmd.command)
            result = FAILED
            ctx.replies.clear()
        self._send(peer, cmds.ack(cmd, result))
        for out_peer, out in ctx.replies:
            self._send(out_peer, out)
        if result == ACCEPTED:
            self.dedup.remember(peer, cmd, result, now)

    def _on_mission(self, peer, state: PeerState, msg, now: float) -> None:
        for out_peer, out in self.missions.handle(peer, msg, now):
            self._send(out_peer, out)

    def _on_mission_set_current(self, peer, state: PeerState, msg, now: float) -> None:
        self.set_current(msg.seq, False)

    def _on_param_request_list(self, peer, state: PeerState, msg, now: float) -> None:
        for value in self.params.all_values(self.vehicle):
            self._send(peer, value)

    def _on_param_request_read(self, peer, state: PeerState, msg, now: float) -> None:
        i = self.params.lookup(msg.param_id, msg.param_index)
        if i is not None:
            self._send(peer, self.params.value_message(self.vehicle, i))

    def _on_param_set(self, peer, state: PeerState, msg, now: float) -> None:
        i, reason = self.params.set(self.vehicle, msg.param_id, msg.param_value)
        if reason is not None:
            self._text(mav.MAV_SEVERITY_WARNING, reason, peer)
        if i is None:
            return
        if reason is not None:
            self._send(peer, self.params.value_message(self.vehicle, i))
        else:
            self._send(None, self.params.value_message(self.vehicle, i))

    def _on_set_mode(self, peer, state: PeerState, msg, now: float) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        mode = self.flavour.decode_custom_mode(msg.base_mode, msg.custom_mode)
        try:
            if mode is None:
                raise Refused(DENIED, "Mode not available")
            result = self.flight.enter(mode)
        except (Refused, DspError) as exc:
            result = exc.result if isinstance(exc, Refused) else DENIED
            self._text(mav.MAV_SEVERITY_WARNING, exc.reason, peer)
        if self.flavour.ack_set_mode_message:
            self._send(peer, mav.MAVLink_command_ack_message(mav.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                                             msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_request_data_stream(self, peer, state: PeerState, msg, now: float) -> None:
        state.streams.request_data_stream(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop), now)

    def _on_timesync(self, peer, state: PeerState, msg, now: float) -> None:
        if msg.tc1 == 0:
            self._send(peer, mav.MAVLink_timesync_message(max(1, int(now * 1e9)), msg.ts1))

    def _on_ping(self, peer, state: PeerState, msg, now: float) -> None:
        if msg.target_system == 0:
            self._send(peer, mav.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                      msg.get_srcComponent()))

    def _on_ftp(self, peer, state: PeerState, msg, now: float) -> None:
        reply = ftp.nak(msg)
        if reply is not None:
            self._send(peer, reply)

    MESSAGE_HANDLERS = {
        "COMMAND_LONG": _on_command, "COMMAND_INT": _on_command,
        **dict.fromkeys(_MISSION_PROTOCOL, _on_mission),
        "MISSION_SET_CURRENT": _on_mission_set_current,
        "PARAM_REQUEST_LIST": _on_param_request_list, "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set, "SET_MODE": _on_set_mode, "REQUEST_DATA_STREAM": _on_request_data_stream,
        "TIMESYNC": _on_timesync, "PING": _on_ping, "FILE_TRANSFER_PROTOCOL": _on_ftp,
    }
    """Message type -> handler; any other type only counts as being heard."""

    # -- answers the command table asks for -------------------------------------------------------
    def requested_message(self, msg_id: int):
        """REQUEST_MESSAGE's answer for ``msg_id``, or None if the vehicle does not have it."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.telemetry.autopilot_version()
        if msg_id == MAVLINK_MSG_ID_PROTOCOL_VERSION:
            return ProtocolVersion()
        if msg_id == mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return None
        return self._build(msg_id, None)

    def set_current(self, seq: int, reset: bool, raise_refusal: bool = False) -> None:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT (refusals raised or told to every peer)."""
        if self.flavour.mission_home_slot and seq == 0 and len(self.executor.items) > 1:
            seq = 1  # ArduPilot: item 0 is home; asking for it starts the mission
        reason = self.executor.set_current(seq, reset)
        if reason is not None:
            if raise_refusal:
                raise Refused(FAILED, reason)
            self._text(mav.MAV_SEVERITY_WARNING, reason)
            return
        self._send(None, self._mission_current())

    def _mission_replaced(self, items: tuple) -> None:
        """An upload completed (or a clear): the executor loads it; a running mission restarts on it."""
        was_running = self.mode is Mode.MISSION
        self.executor.load(items)
        if was_running and self.executor.flyable and self.vehicle.phase is not FlightPhase.LANDING:
            self.executor.start()
        self._send(None, self._mission_current())

    def _home_item(self) -> MissionItem:
        home = self.vehicle.home
        return MissionItem(0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                           int(round(home.lat_deg * 1e7)), int(round(home.lon_deg * 1e7)), float(home.alt_m))

    def _mission_current(self):
        ex = self.executor
        seq = ex.current if ex.flyable else 0
        return self.telemetry.mission_current(seq, ex.total, ex.state, self.mode is Mode.MISSION)

    # -- the step ---------------------------------------------------------------------------
    def before_step(self, now: float) -> None:
        """Apply what is due before the vehicle steps: the mission feed."""
        try:
            self.flight.before_step()
        except DspError as exc:
            self._text(mav.MAV_SEVERITY_ERROR, exc.reason)
        self._flight_notices()

    def service(self, now: float) -> None:
        """Between steps: protocol timers (mission re-requests)."""
        for peer, msg in self.missions.poll(now):
            self._send(peer, msg)

    def after_step(self, events: list[Event], now: float) -> None:
        """React to the step's events and send the telemetry that is due."""
        if events:
            self.flight.on_events(events)
            self._flight_notices()
        self.service(now)
        snap = None
        for state in self.peers.states():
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
            self.peers.expire(now)

    def _flight_notices(self) -> None:
        for notice in self.flight.take_notices():
            if isinstance(notice, ItemReached):
                self._send(None, mav.MAVLink_mission_item_reached_message(notice.seq))
            elif isinstance(notice, CurrentChanged):
                self._send(None, self._mission_current())
            elif isinstance(notice, Text):
                self._text(notice.severity, notice.text)

    def _build(self, msg_id: int, snap):
        """The message ``msg_id`` now (``snap``: this step's snapshot, taken if None and needed)."""
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return self.telemetry.heartbeat(self.mode)
        if msg_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self._mission_current()
        return self.telemetry.build(msg_id, snap)
