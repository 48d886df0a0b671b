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
valid MAVLink to any endpoint from its first valid message (streams while it
sends HEARTBEATs, see :mod:`~protocol.mavlink.peers`). What a heard peer is
sent is capped by a byte budget (:data:`SILENT_BUDGET`, :data:`LIVE_BUDGET`);
who may command is the :class:`~protocol.mavlink.authority.Authority`'s
(signing, allow-list). The transport owns the clocks: ``clock`` (monotonic
wall time, every protocol timer) and ``epoch`` (Unix time: signing
timestamps, SYSTEM_TIME) are passed to the sans-IO parts, never read there.
One instance per vehicle; its system id is the vehicle's robot id.
"""

from __future__ import annotations

import hashlib
import logging
import subprocess
import threading
import time
from pathlib import Path

from sitl.core.events import Event
from sitl.runtime.participant import Host, Participant, UserError

from .authority import Authority, parse_gcs_address
from .codec import Decoder, Encoder
from .endpoints import Endpoint, parse_endpoint, parse_endpoints
from .flavour import Flavour, get_flavour
from .signing import KeyFileError, Signing, key_from_text
from .state_store import StateError, StateFile
from .io_channels import MAX_BACKLOG, MAX_DATAGRAM, Connected, Gone, IoStats, Received
from .io_loop import IoLoop
from .vehicle_link import VehicleLink

__all__ = ["MavlinkTransport", "TransportStats", "make_transport", "load_key", "code_version_hash", "MAX_DATAGRAM",
           "MAX_BACKLOG", "SILENT_BUDGET", "LIVE_BUDGET"]

log = logging.getLogger("sitl.mavlink")

TransportStats = IoStats

SILENT_BUDGET = (10_000, 20_000)
"""What a heard peer that sends no HEARTBEAT may receive: bytes per second on average, bytes at once.

With its streams stopped after :data:`~protocol.mavlink.peers.STREAM_GRACE_S`, this bounds what any
request sequence from a silent (possibly spoofed) sender can make the vehicle send it."""
LIVE_BUDGET = (200_000, 200_000)
"""The same for a heard peer that sends HEARTBEATs (a ground station: all streams at their fastest fit).
Frames beyond a budget are dropped, counted in ``MavlinkTransport.budget_drops``; configured peers have none."""


class _Budget:
    """A token bucket of bytes (wall time)."""

    __slots__ = ("tokens", "at")

    def __init__(self, now: float) -> None:
        self.tokens = float(SILENT_BUDGET[1])
        self.at = now

    def take(self, size: int, now: float, budget: tuple[int, int]) -> bool:
        rate, burst = budget
        self.tokens = min(float(burst), self.tokens + (now - self.at) * rate)
        self.at = now
        if size > self.tokens:
            return False
        self.tokens -= size
        return True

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

    def __init__(self, endpoints: list[Endpoint], flavour: Flavour, clock=time.monotonic, epoch=time.time,
                 authority: Authority | None = None) -> None:
        self.flavour = flavour
        self.clock = clock
        self.epoch = epoch
        """Wall-clock Unix time (s): signing timestamps, SYSTEM_TIME."""
        self.authority = authority if authority is not None else Authority()
        signing = self.authority.signing
        self.io = IoLoop(endpoints, self._request_service, lambda: Decoder(signing, epoch))
        self.link: VehicleLink | None = None
        self._sim: Host | None = None
        self._encoders: dict[object, Encoder] = {}
        self._service_pending = threading.Event()
        self._state: StateFile | None = None
        self._wipe = False
        self._budgets: dict[object, _Budget] = {}
        self.budget_drops = 0
        """Frames not sent because their (heard) peer had used its byte budget."""
        self.state_failures = 0
        self.encode_failures = 0
        """Messages the link produced that could not be packed: logged once per type, counted, not sent."""
        self._failed_types: set[str] = set()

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

    def persist_to(self, state: StateFile, wipe: bool = False) -> None:
        """Keep the parameters set over MAVLink and the mission in ``state`` (``wipe``: start clean)."""
        self._state, self._wipe = state, wipe

    def _start_state(self) -> None:
        state_file = self._state
        try:
            if self._wipe:
                state_file.wipe()
            stored = state_file.load()
            state_file.check_writable()
            if stored is not None:
                self.link.restore(stored, str(state_file.path))
                signing = ("" if stored.signing_key is None else
                           ", signing key set by SETUP_SIGNING" if stored.signing_key else
                           ", signing turned off by SETUP_SIGNING")
                log.info("MAVLink state from %s: %d parameters, %d mission items%s", state_file.path,
                         len(stored.params), len(stored.mission), signing)
        except StateError as exc:
            raise UserError(str(exc)) from None
        self.link.on_change = self._save_state

    def _save_state(self) -> None:
        try:
            self._state.save(self.link.stored_state())
        except OSError as exc:  # the vehicle flies on; the next change tries again
            self.state_failures += 1
            log.error("MAVLink state file %s not written: %s", self._state.path, exc.strerror or exc)

    # -- participant ------------------------------------------------------------------------
    def start(self, sim: Host) -> None:
        self._sim = sim
        now = self.clock()
        self.link = VehicleLink(sim.vehicle, self.flavour, now, self.authority, unix_offset_s=self.epoch() - now,
                                version_hash=code_version_hash())
        if self._state is not None:
            try:
                self._start_state()
            except BaseException:  # a refused state file: nothing opened yet but the IO loop's own pipe
                self.io.stop()
                raise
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
        now = self.clock()
        frames: dict[object, list[bytes]] = {}
        for peer, msg in out:
            targets = peers if peer is None else (peer,)  # an explicit peer: also one just dropped (its goodbye)
            for target in targets:
                state = peers.get(target)
                encoder = self._encoders.get(target)
                if encoder is None:
                    encoder = self._encoders[target] = Encoder(self.link.system_id, signing=self.authority.signing,
                                                               epoch=self.epoch,
                                                               link_id=getattr(target, "endpoint", 0))
                try:
                    frame = encoder.encode(msg, mavlink1=state is not None and state.mavlink1)
                except Exception:  # a field out of its wire range: this message is lost, the vehicle flies on
                    self._encode_failed(msg)
                    continue
                if not frame:
                    continue
                if state is None or not state.announced:
                    budget = self._budgets.get(target)
                    if budget is None:
                        budget = self._budgets[target] = _Budget(now)
                    live = state is not None and state.streaming(now)
                    if not budget.take(len(frame), now, LIVE_BUDGET if live else SILENT_BUDGET):
                        self.budget_drops += 1
                        continue
                frames.setdefault(target, []).append(frame)
        for peer in [p for p in self._encoders if p not in peers]:
            del self._encoders[peer]
            self._budgets.pop(peer, None)
        if frames:
            self.io.send(frames)


    def _encode_failed(self, msg) -> None:
        self.encode_failures += 1
        kind = msg.get_type()
        if kind not in self._failed_types:
            self._failed_types.add(kind)
            log.exception("MAVLink %s could not be packed (%s); dropped (logged once per message type)", kind, msg)


def load_key(path: str) -> bytes:
    """The signing key in the file ``path`` (see :func:`~protocol.mavlink.signing.key_from_text`)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"signing key file {path}: {getattr(exc, 'strerror', None) or exc}") from None
    return key_from_text(text, path)


def code_version_hash() -> bytes:
    """What AUTOPILOT_VERSION reports as the build: the git commit of the running code when it is a clean
    checkout, else the SHA-256 of its source files (sitl, protocol, model) -- 8 bytes either way."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                             capture_output=True, text=True, timeout=2)
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=2)
        if out.returncode == 0 and head.returncode == 0 and not out.stdout.strip():
            return bytes.fromhex(head.stdout.strip())[:8]
    except (OSError, subprocess.SubprocessError, ValueError):
        pass
    digest = hashlib.sha256()
    for package in ("sitl", "protocol", "model"):
        for path in sorted((root / package).rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.digest()[:8]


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
        key = load_key(settings.signing_key) if settings.signing_key else None
        addresses = tuple(parse_gcs_address(a) for a in settings.gcs)
    except (ValueError, KeyFileError) as exc:
        raise UserError(str(exc)) from None
    names = [str(e) for e in endpoints]
    trusted = set()
    for text in settings.signing_trusted:
        name = str(parse_endpoint(text))
        if name not in names:
            raise UserError(f"signing-trusted endpoint {text!r} is not one of the endpoints {names}")
        trusted.add(names.index(name))
    signing = Signing(key, frozenset(trusted))
    authority = Authority(signing, addresses, frozenset(settings.gcs_sysids))
    if not authority.open:
        rules = (["signed frames only"] if key else []) + (
            [f"ground stations {', '.join(settings.gcs)}"] if addresses else []) + (
            [f"system ids {sorted(settings.gcs_sysids)}"] if settings.gcs_sysids else [])
        log.info("MAVLink authority: %s", "; ".join(rules))
    return MavlinkTransport(endpoints, flavour, authority=authority)
