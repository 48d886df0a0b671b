"""The ``mavlink`` transport: the vehicle behind MAVLink 2 on UDP, TCP and serial endpoints.

``sitl --transport mavlink [ENDPOINT ...]`` (see :mod:`protocol.mavlink.endpoints`;
default ``udp:127.0.0.1:14550``) with ``--flavour px4|ardupilot|generic`` and
``--id N`` (the system id).

Threads and queues (nothing is shared without one or the other):

* the **IO** thread runs one selector over every socket and device: it
  reads, decodes with :class:`~protocol.mavlink.codec.Decoder` (each UDP
  datagram on its own; TCP and serial as streams, one decoder per
  connection), puts the valid messages on the inbox and asks the simulation
  to service the link (:meth:`Host.call_soon
  <sitl.runtime.participant.Host.call_soon>`). It also writes the outbox:
  UDP datagrams never block (a full socket buffer drops the datagram, as a
  network would), TCP and serial keep a bounded backlog per connection.
  Senders of garbage get nothing: only a sender of valid MAVLink becomes a
  peer of a listening endpoint;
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

import errno
import itertools
import logging
import os
import queue
import selectors
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

from sitl.runtime.participant import UserError
from sitl.core.events import Event
from sitl.runtime.participant import Host, Participant

from .codec import Decoder, Encoder
from .endpoints import Endpoint, parse_endpoints
from .flavour import Flavour, get_flavour
from .vehicle_link import VehicleLink

__all__ = ["MavlinkTransport", "TransportStats", "make_transport", "MAX_DATAGRAM", "MAX_BACKLOG"]

log = logging.getLogger("sitl.mavlink")

MAX_DATAGRAM = 1400
"""Frames for one UDP peer are bundled into datagrams of at most this many bytes."""
MAX_BACKLOG = 1 << 20
"""Bytes a TCP connection or serial device may have waiting; frames beyond it are dropped."""
RECV_BATCH = 256
"""Datagrams read from one socket before the IO thread looks at the others."""
RECONNECT_INTERVAL_S = 1.0

_RECORDED_IN = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "MISSION_COUNT", "MISSION_CLEAR_ALL",
                          "MISSION_SET_CURRENT", "PARAM_SET"})
_RECORDED_OUT = frozenset({"COMMAND_ACK", "MISSION_ACK", "STATUSTEXT", "MISSION_ITEM_REACHED"})
"""What goes into a recording (``--record``) as text events: commands and their answers, mission
events -- not the telemetry nor each item of a mission transfer."""


@dataclass
class TransportStats:
    """Counters (each written by one thread only)."""

    datagrams_in: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    bytes_out: int = 0
    datagrams_out: int = 0
    dropped_out: int = 0


class _Endpoint:
    """One open endpoint (IO thread after start)."""

    def __init__(self, index: int, spec: Endpoint) -> None:
        self.index = index
        self.spec = spec
        self.sock: socket.socket | None = None
        self.target: tuple | None = None  # udpout
        self.decoder = Decoder()  # datagram endpoints
        self.serial = None
        self.next_connect = 0.0


class _Stream:
    """A TCP connection or a serial device: a byte stream with its decoder and backlog."""

    def __init__(self, peer, endpoint: _Endpoint, sock=None, serial=None) -> None:
        self.peer = peer
        self.endpoint = endpoint
        self.sock = sock
        self.serial = serial
        self.decoder = Decoder()
        self.backlog = bytearray()

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else self.serial.fileno()


class MavlinkTransport(Participant):
    """The MAVLink participant: sockets in one IO thread, the link in the simulation thread."""

    name = "mavlink"

    def __init__(self, endpoints: list[Endpoint], flavour: Flavour) -> None:
        self.endpoints = [_Endpoint(i, spec) for i, spec in enumerate(endpoints)]
        self.flavour = flavour
        self.stats = TransportStats()
        self.link: VehicleLink | None = None
        self._sim: Host | None = None
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._outbox: deque = deque()
        self._encoders: dict[object, Encoder] = {}
        self._service_pending = threading.Event()
        self._stop = threading.Event()
        self._selector = selectors.DefaultSelector()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._streams: dict[object, _Stream] = {}
        self._conn_ids = itertools.count(1)
        self._thread = threading.Thread(target=self._io_loop, name="mavlink-io", daemon=True)
        self.bound: list[tuple[str, int] | None] = []
        """Where each endpoint listens or sends from (host, port) -- port 0 resolved; None for serial."""

    # -- participant ------------------------------------------------------------------------
    def start(self, sim: Host) -> None:
        self._sim = sim
        now = time.monotonic()
        self.link = VehicleLink(sim.vehicle, self.flavour, now)
        try:
            for ep in self.endpoints:
                self._open(ep, now)
        except BaseException:  # close what did open: the simulation never calls close() for us now
            for ep in self.endpoints:
                if ep.sock is not None:
                    ep.sock.close()
            for stream in list(self._streams.values()):
                self._close_stream(stream, announce=False)
            for fd in (self._wake_r, self._wake_w):
                os.close(fd)
            raise
        self._selector.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        self._thread.start()
        # streams opened at start (tcp out, serial) are announced from the IO thread's inbox

    def before_step(self, sim: Host) -> None:
        now = time.monotonic()
        self._drain(now)
        self.link.before_step(now)
        self._flush()

    def after_step(self, sim: Host, events: list[Event]) -> None:
        now = time.monotonic()
        self.link.after_step(events, now)
        self._flush()

    def close(self, sim: Host) -> None:
        self._stop.set()
        self._wake()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for ep in self.endpoints:
            if ep.sock is not None:
                ep.sock.close()
        for stream in list(self._streams.values()):
            self._close_stream(stream, announce=False)
        try:
            self._selector.close()
        except Exception:
            pass
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        log.info("MAVLink closed: %d messages in, %d bytes out, %d frames dropped",
                 self.stats.messages_in, self.stats.bytes_out, self.stats.dropped_out)

    # -- simulation thread -------------------------------------------------------------------
    def _service(self, _vehicle) -> None:
        self._service_pending.clear()
        now = time.monotonic()
        self._drain(now)
        self.link.service(now)
        self._flush()

    def _drain(self, now: float) -> None:
        link = self.link
        recorder = self._sim.recorder if self._sim is not None else None
        while True:
            try:
                kind, peer, payload = self._inbox.get_nowait()
            except queue.Empty:
                return
            if kind == "msg":
                if recorder is not None and payload.get_type() in _RECORDED_IN:
                    recorder.log_event(f"from {_peer_name(peer)}: {payload}", source="mavlink")
                link.receive(peer, payload, now)
            elif kind == "connected":
                link.add_peer(peer, now, announced=True)
            elif kind == "gone":
                link.remove_peer(peer)
                self._encoders.pop(peer, None)

    def _flush(self) -> None:
        out = self.link.take_output()
        if not out:
            return
        recorder = self._sim.recorder if self._sim is not None else None
        if recorder is not None:
            for peer, msg in out:
                if msg.get_type() in _RECORDED_OUT:
                    recorder.log_event(f"to {_peer_name(peer) if peer is not None else 'all'}: {msg}",
                                       _level(msg), source="mavlink")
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
            self._outbox.append(frames)
            self._wake()

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"\x00")
        except (BlockingIOError, OSError):
            pass  # already woken (pipe full) or closing

    # -- opening (simulation thread at start, IO thread for reconnects) -------------------------
    def _open(self, ep: _Endpoint, now: float) -> None:
        spec = ep.spec
        try:
            if spec.kind in ("udpout", "udpin"):
                family, addr = _resolve(spec.host, spec.port, socket.SOCK_DGRAM)
                sock = socket.socket(family, socket.SOCK_DGRAM)
                sock.setblocking(False)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                if spec.kind == "udpin":
                    sock.bind(addr)
                else:
                    sock.bind(("0.0.0.0", 0) if family == socket.AF_INET else ("::", 0))
                    ep.target = addr
                ep.sock = sock
                self._selector.register(sock, selectors.EVENT_READ, ("udp", ep))
                self.bound.append(sock.getsockname()[:2])
                if spec.kind == "udpout":
                    self._inbox.put(("connected", (ep.index, addr[:2]), None))
                log.info("MAVLink %s: %s %s:%d", spec, "listening on" if spec.kind == "udpin" else "sending to",
                         *(sock.getsockname()[:2] if spec.kind == "udpin" else addr[:2]))
            elif spec.kind == "tcpin":
                family, addr = _resolve(spec.host, spec.port, socket.SOCK_STREAM)
                sock = socket.socket(family, socket.SOCK_STREAM)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(addr)
                sock.listen(8)
                sock.setblocking(False)
                ep.sock = sock
                self._selector.register(sock, selectors.EVENT_READ, ("accept", ep))
                self.bound.append(sock.getsockname()[:2])
                log.info("MAVLink %s: serving on %s:%d", spec, *sock.getsockname()[:2])
            elif spec.kind == "tcpout":
                self.bound.append(None)
                self._connect_tcp(ep, now, first=True)
            else:
                self.bound.append(None)
                self._open_serial(ep, now, first=True)
        except OSError as exc:
            raise UserError(f"endpoint {spec}: {exc.strerror or exc}") from None

    def _connect_tcp(self, ep: _Endpoint, now: float, first: bool = False) -> None:
        spec = ep.spec
        try:
            family, addr = _resolve(spec.host, spec.port, socket.SOCK_STREAM)
            sock = socket.create_connection(addr[:2], timeout=1.0)
        except OSError as exc:
            if first:
                log.warning("MAVLink %s: %s; retrying every %g s", spec, exc.strerror or exc, RECONNECT_INTERVAL_S)
            ep.next_connect = now + RECONNECT_INTERVAL_S
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = (ep.index, "tcp", next(self._conn_ids))
        self._add_stream(_Stream(peer, ep, sock=sock))
        log.info("MAVLink %s: connected", spec)

    def _open_serial(self, ep: _Endpoint, now: float, first: bool = False) -> None:
        import serial

        spec = ep.spec
        try:
            port = serial.Serial(spec.device, spec.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            if first:
                raise UserError(f"endpoint {spec}: {exc}") from None
            ep.next_connect = now + RECONNECT_INTERVAL_S
            return
        peer = (ep.index, "serial", spec.device)
        self._add_stream(_Stream(peer, ep, serial=port))
        log.info("MAVLink %s: open", spec)

    def _add_stream(self, stream: _Stream) -> None:
        self._streams[stream.peer] = stream
        self._selector.register(stream.fileno(), selectors.EVENT_READ, ("stream", stream))
        self._inbox.put(("connected", stream.peer, None))
        self._request_service()

    def _close_stream(self, stream: _Stream, announce: bool = True) -> None:
        self._streams.pop(stream.peer, None)
        try:
            self._selector.unregister(stream.fileno())
        except (KeyError, ValueError, OSError):
            pass
        try:
            (stream.sock or stream.serial).close()
        except OSError:
            pass
        if announce:
            self._inbox.put(("gone", stream.peer, None))
            self._request_service()
            ep = stream.endpoint
            if ep.spec.kind in ("tcpout", "serial"):
                ep.next_connect = time.monotonic() + RECONNECT_INTERVAL_S

    def _request_service(self) -> None:
        if self._sim is not None and not self._service_pending.is_set():
            self._service_pending.set()
            self._sim.call_soon(self._service)

    # -- IO thread ---------------------------------------------------------------------------
    def _io_loop(self) -> None:
        sel = self._selector
        while not self._stop.is_set():
            try:
                events = sel.select(timeout=RECONNECT_INTERVAL_S)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            got = False
            for key, mask in events:
                kind, obj = key.data
                try:
                    if kind == "wake":
                        try:
                            while os.read(self._wake_r, 4096):
                                pass
                        except (BlockingIOError, OSError):
                            pass
                    elif kind == "udp":
                        got |= self._read_udp(obj)
                    elif kind == "accept":
                        self._accept(obj)
                    elif kind == "stream":
                        if mask & selectors.EVENT_READ:
                            got |= self._read_stream(obj)
                        if mask & selectors.EVENT_WRITE and obj.peer in self._streams:
                            self._write_stream(obj, b"")
                except Exception:  # one endpoint's trouble must not stop the others
                    log.exception("MAVLink IO on %s failed", kind)
            self._send_outbox()
            self._reconnect()
            if got:
                self._request_service()

    def _read_udp(self, ep: _Endpoint) -> bool:
        got = False
        for _ in range(RECV_BATCH):
            try:
                data, addr = ep.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ICMP port unreachable reported on the socket
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    continue
                raise
            self.stats.datagrams_in += 1
            self.stats.bytes_in += len(data)
            messages = ep.decoder.datagram(data)
            if messages:
                peer = (ep.index, addr[:2])
                for msg in messages:
                    self._inbox.put(("msg", peer, msg))
                self.stats.messages_in += len(messages)
                got = True
        return got

    def _accept(self, ep: _Endpoint) -> None:
        while True:
            try:
                sock, addr = ep.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            peer = (ep.index, "tcp", next(self._conn_ids))
            self._add_stream(_Stream(peer, ep, sock=sock))
            log.info("MAVLink %s: connection from %s:%d", ep.spec, *addr[:2])

    def _read_stream(self, stream: _Stream) -> bool:
        try:
            if stream.sock is not None:
                data = stream.sock.recv(65536)
                if not data:
                    self._close_stream(stream)
                    return False
            else:
                data = stream.serial.read(max(1, stream.serial.in_waiting))
                if not data:
                    return False
        except (BlockingIOError, InterruptedError):
            return False
        except Exception as exc:
            log.info("MAVLink %s: %s", stream.endpoint.spec, exc)
            self._close_stream(stream)
            return False
        self.stats.bytes_in += len(data)
        messages = stream.decoder.stream(data)
        for msg in messages:
            self._inbox.put(("msg", stream.peer, msg))
        self.stats.messages_in += len(messages)
        return bool(messages)

    def _send_outbox(self) -> None:
        while True:
            try:
                frames = self._outbox.popleft()
            except IndexError:
                return
            for peer, chunks in frames.items():
                if peer[1] in ("tcp", "serial"):
                    stream = self._streams.get(peer)
                    if stream is not None:
                        self._write_stream(stream, b"".join(chunks))
                else:
                    self._send_udp(peer, chunks)

    def _send_udp(self, peer, chunks: list[bytes]) -> None:
        ep = self.endpoints[peer[0]]
        addr = peer[1]
        datagram = bytearray()
        for chunk in chunks + [b""]:
            if chunk and len(datagram) + len(chunk) <= MAX_DATAGRAM:
                datagram += chunk
                continue
            if datagram:
                try:
                    ep.sock.sendto(datagram, addr)
                    self.stats.bytes_out += len(datagram)
                    self.stats.datagrams_out += 1
                except (BlockingIOError, InterruptedError):
                    self.stats.dropped_out += 1
                except OSError:
                    self.stats.dropped_out += 1  # nobody listening there (yet): as a network would
            datagram = bytearray(chunk)

    def _write_stream(self, stream: _Stream, data: bytes) -> None:
        if data:
            if len(stream.backlog) + len(data) > MAX_BACKLOG:
                self.stats.dropped_out += 1
                return
            stream.backlog += data
        if not stream.backlog:
            return
        try:
            if stream.sock is not None:
                sent = stream.sock.send(stream.backlog)
            else:
                sent = stream.serial.write(bytes(stream.backlog)) or 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except Exception as exc:
            log.info("MAVLink %s: %s", stream.endpoint.spec, exc)
            self._close_stream(stream)
            return
        self.stats.bytes_out += sent
        del stream.backlog[:sent]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if stream.backlog else 0)
        try:
            self._selector.modify(stream.fileno(), events, ("stream", stream))
        except (KeyError, ValueError, OSError):
            pass

    def _reconnect(self) -> None:
        now = time.monotonic()
        for ep in self.endpoints:
            if ep.spec.kind not in ("tcpout", "serial") or not ep.next_connect or now < ep.next_connect:
                continue
            if any(s.endpoint is ep for s in self._streams.values()):
                ep.next_connect = 0.0
                continue
            ep.next_connect = 0.0
            if ep.spec.kind == "tcpout":
                self._connect_tcp(ep, now)
            else:
                self._open_serial(ep, now)


def _peer_name(peer) -> str:
    """A peer as people read it: ``127.0.0.1:14550``, ``tcp#3``, the serial device."""
    if isinstance(peer, tuple) and len(peer) == 2 and isinstance(peer[1], tuple):
        return f"{peer[1][0]}:{peer[1][1]}"
    if isinstance(peer, tuple) and len(peer) == 3:
        return peer[2] if peer[1] == "serial" else f"tcp#{peer[2]}"
    return str(peer)


def _level(msg) -> str:
    kind = msg.get_type()
    if kind == "COMMAND_ACK":
        return "INFO" if msg.result == 0 else "WARN"
    if kind == "MISSION_ACK":
        return "INFO" if msg.type == 0 else "WARN"
    if kind == "STATUSTEXT":
        return "ERROR" if msg.severity <= 3 else "WARN" if msg.severity == 4 else "INFO"
    return "INFO"


def _resolve(host: str, port: int, kind: int) -> tuple[int, tuple]:
    infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, kind)
    infos.sort(key=lambda info: info[0] != socket.AF_INET)  # IPv4 first, as ground stations expect
    family, _, _, _, addr = infos[0]
    return family, addr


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
