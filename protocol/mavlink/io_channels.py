"""What the MAVLink IO thread works with: peers, inbox items, counters and the channels it reads and writes.

A :class:`Peer` names a ground station by endpoint and address; the inbox
carries :class:`Received`, :class:`Connected` and :class:`Gone` items; an
:class:`EndpointChannel` is one endpoint's socket (with the datagram
decoder of UDP endpoints), a :class:`StreamChannel` one TCP connection or
serial device with its decoder and bounded backlog. Used by the IO thread only.
"""

from __future__ import annotations

import errno
import socket
from collections.abc import Callable
from dataclasses import dataclass

from .codec import Decoder
from .endpoints import Endpoint

__all__ = ["Peer", "Received", "Connected", "Gone", "InboxItem", "IoStats", "EndpointChannel", "StreamChannel",
           "resolve", "MAX_DATAGRAM", "MAX_BACKLOG", "MAX_INBOX", "RECV_BATCH", "RECONNECT_INTERVAL_S",
           "CONNECT_TIMEOUT_S"]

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


class EndpointChannel:
    """One endpoint: its socket (UDP, TCP listener), its datagram decoder, its connect state."""

    def __init__(self, index: int, spec: Endpoint) -> None:
        self.index = index
        self.spec = spec
        self.sock: socket.socket | None = None
        self.decoder = Decoder()  # datagram endpoints
        self.next_connect = 0.0
        self.connecting: socket.socket | None = None
        self.connect_deadline = 0.0
        self.warned = False  # the first failure to connect is logged as a warning, the retries are not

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

    def __init__(self, peer: Peer, endpoint: EndpointChannel, sock=None, serial=None) -> None:
        self.peer = peer
        self.endpoint = endpoint
        self.sock = sock
        self.serial = serial
        self.decoder = Decoder()
        self.backlog = bytearray()

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else self.serial.fileno()


def resolve(host: str, port: int, kind: int) -> tuple[int, tuple]:
    infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, kind)
    infos.sort(key=lambda info: info[0] != socket.AF_INET)  # IPv4 first, as ground stations expect
    family, _, _, _, addr = infos[0]
    return family, addr
