"""The vehicle behind MAVLink, sans IO: messages from ground stations in, messages to them out.

:class:`VehicleLink` is the front door of one vehicle. It checks who sent
each valid message (a peer table slot; authority for the writes, see
:mod:`~protocol.mavlink.authority`), routes it by type to its handler
(:mod:`~protocol.mavlink.message_handlers`) and so to the microservice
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
from .authority import WRITES, Authority
from .codec import fits_the_wire
from .command_table import COMMAND_HANDLERS
from .commands import FAILED, Refused
from .dialect import MAV_COMP_ID_AUTOPILOT1, MAVLINK_MSG_ID_PROTOCOL_VERSION, ProtocolVersion
from .dialect import mavlink as mav
from .flavour import Flavour, Mode
from .failure_injection import FailureInjection
from .flight import Flight
from .mission import MissionItem, MissionService
from .message_handlers import MESSAGE_HANDLERS, refuse
from .mission_items import CurrentChanged, ItemReached, Text, check_item
from .params import make_param_table
from .peers import PeerState, PeerTable
from .state_store import StateError, StoredState
from .telemetry import TelemetryBuilder

__all__ = ["VehicleLink", "LINK_WATCH"]

log = logging.getLogger("sitl.mavlink")

_TARGETED = {"COMMAND_LONG", "COMMAND_INT", "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT",
             "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK",
             "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ",
             "PARAM_SET", "REQUEST_DATA_STREAM", "FILE_TRANSFER_PROTOCOL", "SETUP_SIGNING"}
"""Messages with target_system/target_component: ignored unless addressed to this vehicle (or broadcast)."""

LINK_WATCH = "mavlink"
"""The vehicle's ground-link watch of MAVLink (``[failsafe] mavlink_link_timeout_s``): fed by ground-station
HEARTBEATs, as PX4's ``COM_DL_LOSS_T`` is."""


class VehicleLink:
    """MAVLink front-end of one vehicle (simulation thread only); its system id is the vehicle's robot id."""

    MESSAGE_HANDLERS = MESSAGE_HANDLERS
    """Message type -> handler (:mod:`~protocol.mavlink.message_handlers`); other types only count as heard."""

    def __init__(self, vehicle: Vehicle, flavour: Flavour, now: float, authority: Authority | None = None, *,
                 unix_offset_s: float = 0.0, version_hash: bytes = bytes(8)) -> None:
        """``unix_offset_s``: Unix time minus ``now`` (SYSTEM_TIME); ``version_hash``: AUTOPILOT_VERSION's."""
        self.vehicle = vehicle
        self.authority = authority if authority is not None else Authority()
        """Who may change the vehicle (:mod:`~protocol.mavlink.authority`)."""
        self.flavour = flavour
        self.system_id = vehicle.robot_id
        self.telemetry = TelemetryBuilder(vehicle, flavour, version_hash)
        self.telemetry.unix_offset_s = unix_offset_s
        self.telemetry.now = now
        self.flight = Flight(vehicle, flavour)
        self.executor = self.flight.executor
        self.missions = MissionService(
            lambda item, count: check_item(item, count, vehicle, flavour), self._mission_replaced,
            lambda: self.executor.current, Text,
            self._home_item if flavour.mission_home_slot else None)
        self.params = make_param_table(flavour, self.flight.settings)
        self.failure_injection = FailureInjection()
        """MAV_CMD_INJECT_FAILURE's switch (``SYS_FAILURE_EN``), see :mod:`~protocol.mavlink.failure_injection`."""
        self.params.add(self.failure_injection.param())
        failsafe = vehicle.failsafe_params
        if failsafe.mavlink_link_timeout_s > 0:
            vehicle.watch_ground_link(LINK_WATCH, failsafe.mavlink_link_timeout_s, failsafe.mavlink_link_action)
        self.dedup = cmds.CommandDeduplicator()
        self.peers = PeerTable(self._forget_peer, self.missions.busy)
        self.commands = dict(COMMAND_HANDLERS)
        """MAV_CMD -> handler of this link (see :mod:`~protocol.mavlink.command_table`)."""
        self._out: list[tuple[object, object]] = []
        self._next_expiry = now + 1.0
        self.received = 0
        self.ignored = 0
        self.params_set: dict[str, float] = {}
        """Parameters set over MAVLink (wire units): what ``--state`` keeps."""
        self.signing_set: bytes | None = None
        """The key SETUP_SIGNING last set (b"": turned off), None if none came: what ``--state`` keeps."""
        self.on_change = None
        """Called (no arguments) after a parameter set, a mission replaced or a signing key set: the
        transport persists."""
        self.refused = 0
        """Writes refused for want of authority."""
        self.refused_peers: set = set()
        self.errors = 0
        """Messages whose handling failed inside the vehicle (a bug: logged, counted, the peer unanswered)."""
        self._failed_builds: set[int] = set()
        self.dropped = 0
        """Messages in and out lost to an injected ground-link failure (``vehicle.link_down``)."""

    @property
    def mode(self) -> Mode:
        return self.flight.mode

    # -- peers -----------------------------------------------------------------------------
    def add_peer(self, peer, now: float, announced: bool = False) -> PeerState | None:
        """A ground station to send to: ``announced`` ones (configured) get telemetry before they speak."""
        return self.peers.add(peer, now, announced)

    def remove_peer(self, peer) -> None:
        self.peers.remove(peer)

    def _forget_peer(self, peer) -> None:
        self.forward(self.missions.forget_peer(peer))  # a cancelled upload is told, never left to time out
        self.dedup.forget_peer(peer)
        self.refused_peers.discard(peer)

    # -- output ----------------------------------------------------------------------------
    def send(self, peer, msg) -> None:
        """Queue ``msg`` for ``peer`` (None: every peer)."""
        self._out.append((peer, msg))

    def text(self, severity: int, text: str, peer=None) -> None:
        """STATUSTEXT ``text`` to ``peer`` (None: every peer), in chunks when longer than 50 characters."""
        for msg in self.telemetry.statustext(severity, text):
            self._out.append((peer, msg))

    def forward(self, out: list) -> None:
        """What a microservice returned: messages, and Text notices to turn into STATUSTEXT."""
        for out_peer, msg in out:
            if isinstance(msg, Text):
                self.text(msg.severity, msg.text, out_peer)
            else:
                self.send(out_peer, msg)

    def take_output(self) -> list[tuple[object, object]]:
        """What to send since the last call: ``(peer, message)``, peer None for every peer.

        Nothing while an injected ground-link failure is in force: what would have gone is dropped.
        """
        out, self._out = self._out, []
        if out and self.vehicle.link_down:
            self.dropped += len(out)
            return []
        return out

    # -- input -----------------------------------------------------------------------------
    def receive(self, peer, msg, now: float) -> None:
        """Handle one valid message from ``peer`` (never raises for anything the peer sent).

        A ground station's HEARTBEAT feeds the vehicle's link watch -- only one that has authority
        (signed when signing is on, from an allowed address or system id): a spoofed heartbeat must not
        hold off the link failsafe. While an injected ground-link failure is in force the message never
        arrived.
        """
        if self.vehicle.link_down:
            self.dropped += 1
            return
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.type == mav.MAV_TYPE_GCS and self.authority.allows(peer, msg):
            self.vehicle.ground_link_heard(LINK_WATCH)
        frame = getattr(msg, "_msgbuf", None)
        state = self.peers.heard(peer, now, heartbeat=kind == "HEARTBEAT",
                                 mavlink1=bool(frame) and frame[0] == mav.PROTOCOL_MARKER_V1)
        self.received += 1
        if state is None:  # the table is full of live ground stations
            self.ignored += 1
            return
        if kind in _TARGETED:
            target = getattr(msg, "target_system", 0)
            component = getattr(msg, "target_component", 0)
            if target not in (0, self.system_id) or component not in (0, MAV_COMP_ID_AUTOPILOT1):
                self.ignored += 1
                return
        handler = MESSAGE_HANDLERS.get(kind)
        if handler is None:
            return
        if not fits_the_wire(msg):  # only possible for a message built in Python, never one decoded
            self.ignored += 1
            return
        if kind in WRITES and not (kind == "SETUP_SIGNING" and self.authority.trusted(peer)) \
                and not self.authority.allows(peer, msg):
            refuse(self, peer, msg)
            return
        try:
            handler(self, peer, state, msg, now)
        except Exception:  # a bug must not take the simulator down; the peer sees no answer
            self.errors += 1
            log.exception("MAVLink %s from %s failed", kind, peer)
        self._flight_notices()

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
            self.text(mav.MAV_SEVERITY_WARNING, reason)
            return
        self.send(None, self.mission_current())

    def _mission_replaced(self, items: tuple) -> None:
        """An upload completed (or a clear): the executor loads it; a running mission restarts on it."""
        was_running = self.mode is Mode.MISSION
        self.executor.load(items)
        if was_running and self.executor.flyable and self.vehicle.phase is not FlightPhase.LANDING:
            self.executor.start()
        self.send(None, self.mission_current())
        self.changed()

    def changed(self) -> None:
        """What ``--state`` keeps changed."""
        if self.on_change is not None:
            self.on_change()

    def set_signing_key(self, key: bytes, initial_timestamp: int) -> None:
        """SETUP_SIGNING's key (all zeros or empty: signing off) and the timestamp to start from."""
        signing = self.authority.signing
        signing.set_key(key or None, initial_timestamp)
        self.signing_set = signing.key or b""
        self.changed()

    # -- what survives a restart ------------------------------------------------------------------
    def stored_state(self) -> StoredState:
        """The parameters set over MAVLink and the stored mission (see :mod:`~protocol.mavlink.state_store`)."""
        signing = self.authority.signing
        return StoredState(self.flavour.name, self.system_id, tuple(self.params_set.items()), self.missions.items,
                           self.signing_set, signing.initial_timestamp if self.signing_set is not None else 0)

    def restore(self, state: StoredState, where: str) -> None:
        """Load ``state`` at start, all of it after checking all of it (StateError if anything does not fit)."""
        if (state.flavour, state.system_id) != (self.flavour.name, self.system_id):
            raise StateError(f"state file {where} belongs to a {state.flavour} vehicle with system id "
                             f"{state.system_id}, not this {self.flavour.name} vehicle {self.system_id}")
        for name, value in state.params:
            reason = self.params.check(name, value)
            if reason is not None:
                raise StateError(f"state file {where}: {reason}")
        for item in state.mission:
            problem = check_item(item, len(state.mission), self.vehicle, self.flavour)
            if problem is not None or item.seq != state.mission.index(item):
                raise StateError(f"state file {where}: mission item {item.seq}: "
                                 f"{problem[1] if problem else 'out of sequence'}")
        for name, value in state.params:
            d = self.params.defs[self.params.index[name]]
            try:
                d.set(self.vehicle, value)
            except (ValueError, TypeError) as exc:
                raise StateError(f"state file {where}: {name}: {exc}") from None
            self.params_set[name] = value
        on_change, self.on_change = self.on_change, None
        try:
            self.missions.replace(state.mission)
            if state.signing_key is not None:  # SETUP_SIGNING's key outlives the command line's
                self.set_signing_key(state.signing_key, state.signing_timestamp)
        finally:
            self.on_change = on_change

    def _home_item(self) -> MissionItem:
        home = self.vehicle.home
        return MissionItem(0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                           int(round(home.lat_deg * 1e7)), int(round(home.lon_deg * 1e7)), float(home.alt_m))

    def mission_current(self):
        ex = self.executor
        seq = ex.current if ex.flyable else 0
        return self.telemetry.mission_current(seq, ex.total, ex.state, self.mode is Mode.MISSION)

    # -- the step ---------------------------------------------------------------------------
    def before_step(self, now: float) -> None:
        """Apply what is due before the vehicle steps: failures accepted since the last step, the mission feed."""
        self.failure_injection.apply_pending(self.vehicle)
        try:
            self.flight.before_step()
        except DspError as exc:
            self.text(mav.MAV_SEVERITY_ERROR, exc.reason)
        self._flight_notices()

    def service(self, now: float) -> None:
        """Between steps: protocol timers (mission re-requests)."""
        self.forward(self.missions.poll(now))

    def after_step(self, events: list[Event], now: float) -> None:
        """React to the step's events and send the telemetry that is due."""
        self.telemetry.now = now
        if events:
            self.flight.on_events(events)
            self._flight_notices()
        self.service(now)
        snap = None
        for state in self.peers.states():
            if not state.streaming(now):
                continue
            due = state.streams.due(now)
            if not due:
                continue
            if snap is None:
                snap = self._snapshot()
            for msg_id in due:
                msg = self._build(msg_id, snap)
                if msg is not None:
                    self.send(state.peer, msg)
        if now >= self._next_expiry:
            self._next_expiry = now + 1.0
            self.peers.expire(now)

    def _flight_notices(self) -> None:
        for notice in self.flight.take_notices():
            if isinstance(notice, ItemReached):
                self.send(None, mav.MAVLink_mission_item_reached_message(notice.seq))
            elif isinstance(notice, CurrentChanged):
                self.send(None, self.mission_current())
            elif isinstance(notice, Text):
                self.text(notice.severity, notice.text)

    def _snapshot(self):
        try:
            return self.telemetry.snapshot()
        except Exception:  # a state no message can carry (NaN from a diverged model): no telemetry, no crash
            self._build_failed(-1)
            return None

    def _build(self, msg_id: int, snap):
        """The message ``msg_id`` now (``snap``: this step's snapshot, taken if None and needed).

        None if the vehicle has no such message or its state cannot be put
        into it (logged once per message, counted in :attr:`errors`).
        """
        try:
            if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
                return self.telemetry.heartbeat(self.mode)
            if msg_id == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
                return self.mission_current()
            return self.telemetry.build(msg_id, snap)
        except Exception:
            self._build_failed(msg_id)
            return None

    def _build_failed(self, msg_id: int) -> None:
        self.errors += 1
        if msg_id not in self._failed_builds:
            self._failed_builds.add(msg_id)
            log.exception("MAVLink telemetry %s could not be built", "snapshot" if msg_id < 0 else msg_id)
