"""What the MAVLink IO thread works with: peers, inbox items, counters and the channels it reads and writes.

A :class:`Peer` names a ground station by endpoint and address; the inbox
carries :class:`Received`, :class:`Connected` and :class:`Gone` items; an
:class:`EndpointChannel` is one endpoint's socket (with the datagram
decoder of UDP endpoints), a :class:`StreamChannel` one TCP connection or
serial device with its decoder and bounded backlog. Used by the IO thread only.
"""

from __future__ import annotations

import errno
import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass

from .codec import Decoder
from .endpoints import Endpoint

__all__ = ["Peer", "Received", "Connected", "Gone", "InboxItem", "IoStats", "EndpointChannel", "StreamChannel",
           "resolve", "MAX_DATAGRAM", "MAX_BACKLOG", "MAX_INBOX", "RECV_BATCH", "RECONNECT_INTERVAL_S",
           "CONNECT_TIMEOUT_S", "TCP_BACKLOG", "MAX_TCP_PEERS", "local_address_towards"]

log = logging.getLogger("sitl.mavlink")

MAX_DATAGRAM = 1400
"""Frames for one UDP peer are bundled into datagrams of at most this many bytes."""
MAX_BACKLOG = 1 << 20
"""Bytes a TCP connection or serial device may have waiting; frames beyond it are dropped."""
MAX_INBOX = 10_000
"""Items the inbox holds; beyond it the oldest is dropped (counted in ``IoStats.dropped_in``)."""
RECV_BATCH = 256
"""Datagrams read from one socket before the IO thread looks at the others."""
RECONNECT_INTERVAL_S = 1.0
CONNECT_TIMEOUT_S = 3.0
TCP_BACKLOG = 128
"""Connections a ``tcpin:`` endpoint queues before accepting them (all pending are accepted each loop)."""
MAX_TCP_PEERS = 16
"""TCP ground stations connected at once; a further connection is closed at once, with one log line per burst."""
"""A ``tcp:`` connect not completed after this long is abandoned and retried."""


@dataclass(frozen=True)
class Peer:
    """A ground station as the transport knows it: endpoint ``index``, ``kind`` and where.

    ``address`` is (host, port) for UDP, the connection number for TCP, the
    device path for serial.
    """

    endpoint: int
    kind: str  # "udp" | "tcp" | "serial"
    address: object
    remote: tuple | None = None
    """The (host, port) a TCP connection comes from or goes to."""

    @property
    def host_port(self) -> tuple | None:
        """Where the ground station is on the network (None for serial)."""
        return self.address if self.kind == "udp" else self.remote

    def __str__(self) -> str:
        if self.kind == "udp":
            return f"{self.address[0]}:{self.address[1]}"
        return f"tcp#{self.address}" if self.kind == "tcp" else str(self.address)


@dataclass(frozen=True)
class Received:
    """A valid message from ``peer``."""

    peer: Peer
    msg: object


@dataclass(frozen=True)
class Connected:
    """A configured peer appeared (a ``udp:`` target, a TCP connection, a serial device)."""

    peer: Peer


@dataclass(frozen=True)
class Gone:
    """A stream peer disconnected."""

    peer: Peer


InboxItem = Received | Connected | Gone


@dataclass
class IoStats:
    """Counters (each written by the IO thread only)."""

    datagrams_in: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    dropped_in: int = 0
    bytes_out: int = 0
    datagrams_out: int = 0
    dropped_out: int = 0
    refused_connections: int = 0


class EndpointChannel:
    """One endpoint: its socket (UDP, TCP listener), its datagram decoder, its connect state."""

    def __init__(self, index: int, spec: Endpoint, decoder: Decoder) -> None:
        self.index = index
        self.spec = spec
        self.sock: socket.socket | None = None
        self.decoder = decoder  # datagram endpoints
        self.next_connect = 0.0
        self.connecting: socket.socket | None = None
        self.connect_deadline = 0.0
        self.refusing = False  # a burst of connections beyond MAX_TCP_PEERS is being refused (logged once)
        self.warned = False  # the first failure to connect is logged as a warning, the retries are not

    def open_datagram(self) -> tuple | None:
        """Open a ``udpin:`` socket where written, or a ``udp:`` one on the interface reaching its target
        (returned, the configured peer); OSError if it cannot be."""
        spec = self.spec
        family, addr = resolve(spec.host, spec.port, socket.SOCK_DGRAM)
        sock = self.sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if spec.kind == "udpin":
            sock.bind(addr)
            log.info("MAVLink %s: listening on %s:%d", spec, *sock.getsockname()[:2])
            return None
        sock.bind((local_address_towards(family, addr), 0))
        log.info("MAVLink %s: sending to %s:%d from %s:%d", spec, *addr[:2], *sock.getsockname()[:2])
        return tuple(addr[:2])

    def open_listener(self) -> None:
        """Open a ``tcpin:`` listening socket (backlog TCP_BACKLOG); OSError if it cannot be."""
        family, addr = resolve(self.spec.host, self.spec.port, socket.SOCK_STREAM)
        sock = self.sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(TCP_BACKLOG)
        sock.setblocking(False)
        log.info("MAVLink %s: serving on %s:%d", self.spec, *sock.getsockname()[:2])

    def read_datagrams(self, stats: "IoStats", put: Callable[["InboxItem"], None]) -> bool:
        """Read what is waiting (at most RECV_BATCH datagrams); True if a valid message came."""
        ep = self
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
            stats.datagrams_in += 1
            stats.bytes_in += len(data)
            messages = ep.decoder.datagram(data)
            if messages:
                peer = Peer(ep.index, "udp", tuple(addr[:2]))
                for msg in messages:
                    put(Received(peer, msg))
                stats.messages_in += len(messages)
                got = True
        return got

    def send_datagrams(self, peer: "Peer", chunks: list[bytes], stats: "IoStats") -> None:
        """Send ``chunks`` (whole frames) to ``peer`` bundled in datagrams; never blocks (drops, counted)."""
        sock = self.sock
        datagram = bytearray()
        for chunk in chunks + [b""]:
            if chunk and len(datagram) + len(chunk) <= MAX_DATAGRAM:
                datagram += chunk
                continue
            if datagram:
                try:
                    sock.sendto(datagram, peer.address)
                    stats.bytes_out += len(datagram)
                    stats.datagrams_out += 1
                except OSError:  # full buffer, or nobody listening there (yet): as a network would
                    stats.dropped_out += 1
            datagram = bytearray(chunk)


class StreamChannel:
    """A TCP connection or a serial device: a byte stream with its decoder and backlog."""

    def __init__(self, peer: Peer, endpoint: EndpointChannel, decoder: Decoder, sock=None, serial=None) -> None:
        self.peer = peer
        self.endpoint = endpoint
        self.sock = sock
        self.serial = serial
        self.decoder = decoder
        self.backlog = bytearray()

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else self.serial.fileno()

    def read(self, stats: IoStats, put: Callable[[InboxItem], None]) -> bool | None:
        """Read what is waiting and put its messages; True if any came, None if the stream is closed or broken."""
        try:
            if self.sock is not None:
                data = self.sock.recv(65536)
                if not data:
                    return None
            else:
                data = self.serial.read(max(1, self.serial.in_waiting))
                if not data:
                    return False
        except (BlockingIOError, InterruptedError):
            return False
        except Exception as exc:
            log.info("MAVLink %s: %s", self.endpoint.spec, exc)
            return None
        stats.bytes_in += len(data)
        messages = self.decoder.stream(data)
        for msg in messages:
            put(Received(self.peer, msg))
        stats.messages_in += len(messages)
        return bool(messages)

    def write(self, data: bytes, stats: IoStats) -> bool:
        """Queue ``data`` (dropped, counted, beyond MAX_BACKLOG) and send what the device takes; False if broken."""
        if data:
            if len(self.backlog) + len(data) > MAX_BACKLOG:
                stats.dropped_out += 1
                return True
            self.backlog += data
        if not self.backlog:
            return True
        try:
            if self.sock is not None:
                sent = self.sock.send(self.backlog)
            else:
                sent = self.serial.write(bytes(self.backlog)) or 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except Exception as exc:
            log.info("MAVLink %s: %s", self.endpoint.spec, exc)
            return False
        stats.bytes_out += sent
        del self.backlog[:sent]
        return True


def resolve(host: str, port: int, kind: int) -> tuple[int, tuple]:
    infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, kind)
    infos.sort(key=lambda info: info[0] != socket.AF_INET)  # IPv4 first, as ground stations expect
    family, _, _, _, addr = infos[0]
    return family, addr


def local_address_towards(family: int, addr: tuple) -> str:
    """The local address of the interface that reaches ``addr`` (127.0.0.1 for a loopback target).

    A ``udp:`` endpoint's socket binds there, so it listens on that
    interface only -- never on every interface.
    """
    probe = socket.socket(family, socket.SOCK_DGRAM)
    try:
        probe.connect(addr)  # UDP: only a route lookup, nothing is sent
        return probe.getsockname()[0]
    finally:
        probe.close()
