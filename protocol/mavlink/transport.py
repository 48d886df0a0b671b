"""The ``mavlink`` transport: the vehicle behind MAVLink 2 on UDP, TCP and serial endpoints.

``sitl --transport mavlink [ENDPOINT ...]`` (see :mod:`protocol.mavlink.endpoints`;
default ``udp:127.0.0.1:14550``) with ``--flavour px4|ardupilot|generic`` and
``--id N`` (the system id).

Threads and queues (nothing is shared without one or the other):

* the **IO** thread (:mod:`~protocol.mavlink.io_loop`) runs one selector
  over every socket and device, puts the valid messages on a bounded inbox
  and asks the simulation to service the link (:meth:`Host.call_soon
  <sitl.runtime.participant.Host.call_soon>`); it writes the outbox without
  ever blocking. Senders of garbage get nothing: only a sender of valid
  MAVLink becomes a peer of a listening endpoint;
* the **simulation** thread runs the :class:`~protocol.mavlink.vehicle_link.VehicleLink`:
  it applies the inbox -- at once between two steps when the clock is
  paced, and in any case before the next step -- steps, then emits the
  telemetry that is due; it packs every message for each peer (each peer has
  its own sequence numbers) and puts the bytes on the outbox, which never blocks.

Who hears the vehicle: the target of a ``udp:`` endpoint, a ``tcp:`` server
it connected to and a serial device from the start; every ground station
connected to a ``tcpin:`` endpoint from its connection; every sender of
valid MAVLink to any endpoint from its first valid message.
"""

from __future__ import annotations

import logging
import threading
import time

from sitl.core.events import Event
from sitl.runtime.participant import Host, Participant, UserError

from .codec import Encoder
from .endpoints import Endpoint, parse_endpoints
from .flavour import Flavour, get_flavour
from .io_channels import MAX_BACKLOG, MAX_DATAGRAM, Connected, Gone, IoStats, Received
from .io_loop import IoLoop
from .vehicle_link import VehicleLink

__all__ = ["MavlinkTransport", "TransportStats", "make_transport", "MAX_DATAGRAM", "MAX_BACKLOG"]

log = logging.getLogger("sitl.mavlink")

TransportStats = IoStats

_RECORDED_IN = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_COUNT", "MISSION_CLEAR_ALL",
                          "MISSION_SET_CURRENT", "PARAM_SET"})
_RECORDED_OUT = frozenset({"COMMAND_ACK", "MISSION_ACK", "STATUSTEXT", "MISSION_ITEM_REACHED"})
"""What goes into a recording (``--record``) as text events: commands and their answers, mission
events -- not the telemetry nor each item of a mission transfer."""


class MavlinkTransport(Participant):
    """The MAVLink participant of one vehicle: sockets in one IO thread, the link in the simulation thread.

    One instance per vehicle; its system id is the vehicle's robot id.
    ``clock`` is the wall clock (monotonic seconds) every protocol timer reads.
    """

    name = "mavlink"

    def __init__(self, endpoints: list[Endpoint], flavour: Flavour, clock=time.monotonic) -> None:
        self.flavour = flavour
        self.clock = clock
        self.io = IoLoop(endpoints, self._request_service)
        self.link: VehicleLink | None = None
        self._sim: Host | None = None
        self._encoders: dict[object, Encoder] = {}
        self._service_pending = threading.Event()

    @property
    def stats(self) -> IoStats:
        return self.io.stats

    @property
    def endpoints(self):
        return self.io.endpoints

    @property
    def bound(self) -> list:
        """Where each endpoint listens or sends from (host, port); None for tcp: and serial."""
        return self.io.bound

    # -- participant ------------------------------------------------------------------------
    def start(self, sim: Host) -> None:
        self._sim = sim
        self.link = VehicleLink(sim.vehicle, self.flavour, self.clock())
        self.io.open()

    def before_step(self, sim: Host) -> None:
        now = self.clock()
        self._drain(now)
        self.link.before_step(now)
        self._flush()

    def after_step(self, sim: Host, events: list[Event]) -> None:
        self.link.after_step(events, self.clock())
        self._flush()

    def close(self, sim: Host) -> None:
        self.io.stop()
        s = self.stats
        log.info("MAVLink closed: %d messages in (%d dropped), %d bytes out, %d frames dropped",
                 s.messages_in, s.dropped_in, s.bytes_out, s.dropped_out)

    # -- simulation thread -------------------------------------------------------------------
    def _request_service(self) -> None:
        """IO thread: the inbox grew; have the simulation thread drain it soon."""
        if self._sim is not None and not self._service_pending.is_set():
            self._service_pending.set()
            self._sim.call_soon(self._service)

    def _service(self, _vehicle) -> None:
        self._service_pending.clear()
        now = self.clock()
        self._drain(now)
        self.link.service(now)
        self._flush()

    def _drain(self, now: float) -> None:
        link, inbox = self.link, self.io.inbox
        recorder = self._sim.recorder if self._sim is not None else None
        while inbox:
            item = inbox.popleft()
            if isinstance(item, Received):
                if recorder is not None and item.msg.get_type() in _RECORDED_IN:
                    recorder.log_event(f"from {item.peer}: {item.msg}", source="mavlink")
                link.receive(item.peer, item.msg, now)
            elif isinstance(item, Connected):
                link.add_peer(item.peer, now, announced=True)
            elif isinstance(item, Gone):
                link.remove_peer(item.peer)
                self._encoders.pop(item.peer, None)

    def _flush(self) -> None:
        out = self.link.take_output()
        if not out:
            return
        recorder = self._sim.recorder if self._sim is not None else None
        if recorder is not None:
            for peer, msg in out:
                if msg.get_type() in _RECORDED_OUT:
                    recorder.log_event(f"to {peer if peer is not None else 'all'}: {msg}", _level(msg),
                                       source="mavlink")
        peers = self.link.peers
        frames: dict[object, list[bytes]] = {}
        for peer, msg in out:
            targets = peers if peer is None else ((peer,) if peer in peers else ())
            for target in targets:
                encoder = self._encoders.get(target)
                if encoder is None:
                    encoder = self._encoders[target] = Encoder(self.link.system_id)
                frames.setdefault(target, []).append(encoder.encode(msg))
        for peer in [p for p in self._encoders if p not in peers]:
            del self._encoders[peer]
        if frames:
            self.io.send(frames)


def _level(msg) -> str:
    kind = msg.get_type()
    if kind == "COMMAND_ACK":
        return "INFO" if msg.result == 0 else "WARN"
    if kind == "MISSION_ACK":
        return "INFO" if msg.type == 0 else "WARN"
    if kind == "STATUSTEXT":
        return "ERROR" if msg.severity <= 3 else "WARN" if msg.severity == 4 else "INFO"
    return "INFO"


def make_transport(settings) -> MavlinkTransport:
    """The transport ``sitl --transport mavlink`` asks for: its endpoints and flavour.

    ``settings`` is the ``[mavlink]`` section (:class:`sitl.runtime.config.MavlinkSettings`).
    """
    endpoints = parse_endpoints(list(settings.endpoints))
    try:
        flavour = get_flavour(settings.flavour)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return MavlinkTransport(endpoints, flavour)
