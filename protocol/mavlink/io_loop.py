"""The MAVLink IO thread: one selector over every socket and serial device, and nothing else.

It reads, decodes with :class:`~protocol.mavlink.codec.Decoder` (each UDP
datagram on its own; TCP and serial as streams, one decoder per
connection) and puts typed items (:class:`Received`, :class:`Connected`,
:class:`Gone`) on a bounded inbox -- when full the oldest item is dropped
and counted, as the DSP's outbox does. It writes what the simulation thread
queued: UDP datagrams never block (a full socket buffer drops the datagram,
as a network would); TCP and serial keep a bounded backlog per connection.

Nothing here blocks the loop: a ``tcp:`` connect is non-blocking and
completes on write readiness (an unreachable server is retried every
:data:`RECONNECT_INTERVAL_S` while the other endpoints go on), and every
socket is non-blocking. The thread owns its sockets once started and closes
them itself when it stops, so a :meth:`IoLoop.stop` whose join timed out
never pulls a socket from under it.
"""

from __future__ import annotations

import errno
import itertools
import logging
import os
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Callable

from sitl.runtime.participant import BackgroundThread, UserError

from .codec import Decoder
from .endpoints import Endpoint
from .io_channels import (CONNECT_TIMEOUT_S, MAX_INBOX, MAX_TCP_PEERS, RECONNECT_INTERVAL_S,
                          Connected, EndpointChannel, Gone, InboxItem, IoStats, Peer, StreamChannel,
                          resolve)

__all__ = ["IoLoop"]

log = logging.getLogger("sitl.mavlink")

class IoLoop:
    """Sockets and devices of the MAVLink endpoints; ``on_input()`` is called (IO thread) when the inbox grew.

    ``decoder()`` makes the decoder of each endpoint and connection (with the vehicle's signing).
    """

    def __init__(self, endpoints: list[Endpoint], on_input: Callable[[], None],
                 decoder: Callable[[], Decoder] = Decoder) -> None:
        self._decoder = decoder
        self.endpoints = [EndpointChannel(i, spec, decoder()) for i, spec in enumerate(endpoints)]
        self.stats = IoStats()
        self.inbox: deque[InboxItem] = deque(maxlen=MAX_INBOX)
        self.bound: list[tuple[str, int] | None] = []
        """Where each endpoint listens or sends from (host, port) -- port 0 resolved; None for tcp:, serial."""
        self._on_input = on_input
        self._outbox: deque[dict[Peer, list[bytes]]] = deque()
        self._stop = threading.Event()
        self._selector = selectors.DefaultSelector()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        self._streams: dict[Peer, StreamChannel] = {}
        self._conn_ids = itertools.count(1)
        self._thread = BackgroundThread(self._run, "mavlink-io")

    # -- life cycle (simulation thread) --------------------------------------------------------
    def open(self) -> None:
        """Open every endpoint (UserError naming the endpoint if one cannot be), then start the thread."""
        now = time.monotonic()
        try:
            for ep in self.endpoints:
                self._open(ep, now)
        except BaseException:  # close what did open: nobody calls stop() for a failed start
            self._close_all()
            raise
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread; it closes every socket itself. If it does not stop in time, it is left to."""
        self._stop.set()
        self.wake()
        if not self._thread.is_alive():
            if self._thread.ident is None:  # never started
                self._close_all()
            return
        self._thread.join(timeout=timeout_s)
        if self._thread.is_alive():
            log.warning("MAVLink IO thread did not stop within %g s; it closes its sockets when it does", timeout_s)

    def send(self, frames: dict[Peer, list[bytes]]) -> None:
        """Queue ``frames`` (peer -> encoded frames) for the IO thread (never blocks)."""
        self._outbox.append(frames)
        self.wake()

    def wake(self) -> None:
        if self._stop.is_set() and not self._thread.is_alive():
            return  # its pipe is closed (and the descriptor may be reused)
        try:
            os.write(self._wake_w, b"\x00")
        except OSError:
            pass  # already woken (pipe full) or closing

    def _put(self, item: InboxItem) -> None:
        if len(self.inbox) >= MAX_INBOX:
            self.stats.dropped_in += 1  # the deque drops the oldest
        self.inbox.append(item)

    # -- opening ------------------------------------------------------------------------------------
    def _open(self, ep: EndpointChannel, now: float) -> None:
        spec = ep.spec
        try:
            if spec.kind in ("udpout", "udpin"):
                target = ep.open_datagram()
                self._selector.register(ep.sock, selectors.EVENT_READ, ("udp", ep))
                self.bound.append(ep.sock.getsockname()[:2])
                if target is not None:
                    self._put(Connected(Peer(ep.index, "udp", target)))
            elif spec.kind == "tcpin":
                ep.open_listener()
                self._selector.register(ep.sock, selectors.EVENT_READ, ("accept", ep))
                self.bound.append(ep.sock.getsockname()[:2])
            elif spec.kind == "tcpout":
                self.bound.append(None)
                self._connect_tcp(ep, now)
            else:
                self.bound.append(None)
                self._open_serial(ep, now, first=True)
        except OSError as exc:
            raise UserError(f"endpoint {spec}: {exc.strerror or exc}") from None

    def _connect_tcp(self, ep: EndpointChannel, now: float) -> None:
        """Start a non-blocking connect; it completes in :meth:`_connected` on write readiness."""
        spec = ep.spec
        try:
            family, addr = resolve(spec.host, spec.port, socket.SOCK_STREAM)
            sock = socket.socket(family, socket.SOCK_STREAM)
            sock.setblocking(False)
            code = sock.connect_ex(addr[:2])
            if code not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EAGAIN):
                sock.close()
                raise OSError(code, os.strerror(code))
        except OSError as exc:
            self._connect_failed(ep, exc.strerror or str(exc), now)
            return
        ep.connecting, ep.connect_deadline = sock, now + CONNECT_TIMEOUT_S
        self._selector.register(sock, selectors.EVENT_WRITE, ("connecting", ep))

    def _connected(self, ep: EndpointChannel) -> None:
        sock, ep.connecting = ep.connecting, None
        if sock is None:
            return
        self._selector.unregister(sock)
        code = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        if code != 0:
            sock.close()
            self._connect_failed(ep, os.strerror(code), time.monotonic())
            return
        ep.warned = False
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        remote = tuple(sock.getpeername()[:2])
        peer = Peer(ep.index, "tcp", next(self._conn_ids), remote)
        self._add_stream(StreamChannel(peer, ep, self._decoder(), sock=sock))
        log.info("MAVLink %s: connected", ep.spec)

    @staticmethod
    def _connect_failed(ep: EndpointChannel, why: str, now: float) -> None:
        if not ep.warned:
            log.warning("MAVLink %s: %s; retrying every %g s", ep.spec, why, RECONNECT_INTERVAL_S)
            ep.warned = True
        ep.next_connect = now + RECONNECT_INTERVAL_S

    def _open_serial(self, ep: EndpointChannel, now: float, first: bool = False) -> None:
        import serial

        spec = ep.spec
        try:
            port = serial.Serial(spec.device, spec.baud, timeout=0, write_timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            if first:
                raise UserError(f"endpoint {spec}: {exc}") from None
            ep.next_connect = now + RECONNECT_INTERVAL_S
            return
        self._add_stream(StreamChannel(Peer(ep.index, "serial", spec.device), ep, self._decoder(), serial=port))
        log.info("MAVLink %s: open", spec)

    def _add_stream(self, stream: StreamChannel) -> None:
        self._streams[stream.peer] = stream
        self._selector.register(stream.fileno(), selectors.EVENT_READ, ("stream", stream))
        self._put(Connected(stream.peer))
        self._on_input()

    def _close_stream(self, stream: StreamChannel, announce: bool = True) -> None:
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
            self._put(Gone(stream.peer))
            self._on_input()
            ep = stream.endpoint
            if ep.spec.kind in ("tcpout", "serial"):
                ep.next_connect = time.monotonic() + RECONNECT_INTERVAL_S

    def _close_all(self) -> None:
        for ep in self.endpoints:
            for sock in (ep.sock, ep.connecting):
                if sock is not None:
                    sock.close()
            ep.sock = ep.connecting = None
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

    # -- the thread ------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._loop()
        finally:
            self._close_all()

    def _loop(self) -> None:
        sel = self._selector
        while not self._stop.is_set():
            try:
                events = sel.select(timeout=RECONNECT_INTERVAL_S / 4)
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
                        except OSError:
                            pass
                    elif kind == "udp":
                        got |= obj.read_datagrams(self.stats, self._put)
                    elif kind == "accept":
                        self._accept(obj)
                    elif kind == "connecting":
                        self._connected(obj)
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
                self._on_input()

    def _accept(self, ep: EndpointChannel) -> None:
        """Accept every pending connection; beyond MAX_TCP_PEERS each is closed at once (logged once per burst)."""
        while True:
            try:
                sock, addr = ep.sock.accept()
            except (BlockingIOError, InterruptedError):
                ep.refusing = False
                return
            except OSError as exc:  # e.g. EMFILE: out of descriptors; the next loop tries again
                log.warning("MAVLink %s: accept failed: %s", ep.spec, exc.strerror or exc)
                return
            if sum(s.peer.kind == "tcp" for s in self._streams.values()) >= MAX_TCP_PEERS:
                sock.close()
                self.stats.refused_connections += 1
                if not ep.refusing:
                    ep.refusing = True
                    log.warning("MAVLink %s: connection from %s:%d refused: %d TCP ground stations connected "
                                "already (the most)", ep.spec, *addr[:2], MAX_TCP_PEERS)
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            peer = Peer(ep.index, "tcp", next(self._conn_ids), tuple(addr[:2]))
            self._add_stream(StreamChannel(peer, ep, self._decoder(), sock=sock))
            log.info("MAVLink %s: connection from %s:%d", ep.spec, *addr[:2])

    def _read_stream(self, stream: StreamChannel) -> bool:
        got = stream.read(self.stats, self._put)
        if got is None:
            self._close_stream(stream)
            return False
        return got

    def _send_outbox(self) -> None:
        while self._outbox:
            frames = self._outbox.popleft()
            for peer, chunks in frames.items():
                if peer.kind == "udp":
                    self.endpoints[peer.endpoint].send_datagrams(peer, chunks, self.stats)
                else:
                    stream = self._streams.get(peer)
                    if stream is not None:
                        self._write_stream(stream, b"".join(chunks))

    def _write_stream(self, stream: StreamChannel, data: bytes) -> None:
        if not stream.write(data, self.stats):
            self._close_stream(stream)
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if stream.backlog else 0)
        try:
            self._selector.modify(stream.fileno(), events, ("stream", stream))
        except (KeyError, ValueError, OSError):
            pass

    def _reconnect(self) -> None:
        now = time.monotonic()
        for ep in self.endpoints:
            if ep.connecting is not None and now >= ep.connect_deadline:
                sock, ep.connecting = ep.connecting, None
                self._selector.unregister(sock)
                sock.close()
                self._connect_failed(ep, f"no answer within {CONNECT_TIMEOUT_S:g} s", now)
            if ep.spec.kind not in ("tcpout", "serial") or not ep.next_connect or now < ep.next_connect:
                continue
            ep.next_connect = 0.0
            if ep.connecting is not None or any(s.endpoint is ep for s in self._streams.values()):
                continue
            if ep.spec.kind == "tcpout":
                self._connect_tcp(ep, now)
            else:
                self._open_serial(ep, now)
