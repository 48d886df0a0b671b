"""The ground side of a PCComm link: a small Bridge Module client over a serial port.

:class:`BridgeClient` wraps an open port (a pyserial ``Serial`` or a
:class:`~protocol.dsp.serial_port.PtyPort`): a reader thread decodes everything the
DSP sends (acks, flow control, errors, state) into a history any thread can
wait on, and the sending methods encode and write frames. It is what
``sitl-tools bridge`` drives and what the tests use::

    with BridgeClient.open("/dev/pts/5") as bridge:
        bridge.request(WritePort16(10000, 0x7F))          # -> WritePort16Ack(...)
        bridge.request(StateTxOn())
        bridge.send_waypoint(GeoWaypoint(374106000, -60023000, 3000, 0.0))
        bridge.wait_for(lambda r: isinstance(r.message, StateReport), timeout=2.0)

Matching answers to commands. The protocol has no sequence numbers: an ack
carries its command's code, an error its code and a detail. :meth:`request`
sends one command and returns the first message after it that answers it --
the ack of the same code (for PING, the same token too), or an error that
names it (error 3/4 naming its code; error 5/6/8/9 naming its port or
code). That is exact for a client that sends one command at a time, as a
Bridge Module does. A command broken on the line (error 1) is not matched:
nothing says which frame it was, so :meth:`request` times out and the caller
may send it again. Nor is an error 3 whose detail is the frame type ``C``:
the encoder never sends the empty ``C`` frame that draws it, and the
inter-byte timeout reports it for a bogus frame that line noise opened --
one that may have swallowed this very command, which the DSP then finds and
answers right after.

The client's own receiver applies the inter-byte timeout too (the reader
stamps bytes with ``time.monotonic()`` and polls when a read is empty), so
noise from the DSP side cannot hold its answers back either.

Flow control. Waypoints are not acknowledged; the ``F`` flag is the only
back-pressure. :meth:`send_waypoint` waits until the flag says there is room,
sends the waypoint and then a PING: the DSP answers frames in order and
sends flow control as soon as a waypoint fills the buffer, so when the PING's
ack is in, the client knows both whether that waypoint was refused (error 7
or 10 before the ack) and whether it may send the next one.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable

from sitl.runtime.participant import BackgroundThread

from . import messages as m
from .encoder import encode
from .frames import FrameType
from .serial_port import DEFAULT_BAUD, READ_TIMEOUT_S, open_serial, read_chunk
from .receiver import Direction, FrameError, Receiver

__all__ = ["BridgeClient", "Received", "LinkClosed", "answers"]

BARRIER_TOKEN_BASE = 0xB0000000
"""PING tokens :meth:`BridgeClient.send_waypoint` uses for its barriers (0xB0000000 + n)."""


class LinkClosed(ConnectionError):
    """The port failed or was closed while waiting."""


@dataclass(frozen=True, slots=True)
class Received:
    """One decoded frame from the DSP (or a frame the client could not decode)."""

    index: int
    """Position in the client's history: 0 for the first frame received."""
    wall: float
    """``time.monotonic()`` when it was decoded."""
    message: m.DspMessage | FrameError


def answers(command: m.Command, message) -> bool:
    """Whether ``message`` (from the DSP) is the answer to ``command``: its ack or its refusal."""
    if isinstance(message, m.Ack):
        if message.code != command.code:
            return False
        return not isinstance(command, m.Ping) or message.token == command.token
    if isinstance(message, m.ErrorReport):
        code, detail = message.code, message.detail
        if code in (3, 4):
            return detail == int(command.code)
        if code in (5, 6, 8, 9, 24):  # 24: refused after a crash
            return detail == getattr(command, "port", None) or detail == int(command.code)
    return False


class BridgeClient:
    """A Bridge Module's view of the link: send frames, wait for what the DSP sends.

    Parameters
    ----------
    port
        An open port with ``read(size)`` (a short ``timeout``), ``in_waiting``,
        ``write(data)`` and ``close()``. The client closes it on :meth:`close`.
    history
        How many received frames are kept for :meth:`wait_for` and
        :attr:`received`.
    on_message
        Called in the reader thread with each :class:`Received`.
    keep_raw
        Keep every byte received too (:meth:`raw_bytes`), e.g. to compare
        frames byte for byte.
    """

    def __init__(self, port, *, history: int = 200_000,
                 on_message: Callable[[Received], None] | None = None, keep_raw: bool = False) -> None:
        self.port = port
        self.on_message = on_message
        self.may_send: bool | None = None
        """The last flow-control flag received (None: none yet)."""
        self.last_state: m.StateReport | None = None
        """The last state message received."""
        self.error: BaseException | None = None
        """Why the reader stopped, if the port failed."""
        self._raw = bytearray() if keep_raw else None
        self._history: deque[Received] = deque(maxlen=history)
        self._count = 0
        self._cond = threading.Condition()
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self._tokens = itertools.count(1)
        self._barriers_sent = 0
        self._thread = BackgroundThread(self._read_loop, "bridge-reader")
        self._thread.start()

    @classmethod
    def open(cls, path: str, baud: int = DEFAULT_BAUD, **kwargs) -> "BridgeClient":
        """A client on the serial device (or pseudo-terminal) at ``path``, opened with pyserial."""
        return cls(open_serial(path, baud, timeout=READ_TIMEOUT_S), **kwargs)

    # -- life cycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the reader and close the port (idempotent)."""
        self._stop.set()
        cancel = getattr(self.port, "cancel_read", None)  # the reader stops now, not at its read's timeout
        if cancel is not None:
            try:
                cancel()
            except Exception:
                pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        try:
            self.port.close()
        except Exception:
            pass
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __enter__(self) -> "BridgeClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    # -- receiving ------------------------------------------------------------------------------
    def _read_loop(self) -> None:
        receiver = Receiver(Direction.DSP_TO_PC)
        port = self.port
        try:
            while not self._stop.is_set():
                data, now = read_chunk(port, receiver.pending_bytes > 0)
                if data:
                    if self._raw is not None:
                        with self._cond:
                            self._raw += data
                    events = receiver.feed(data, now)
                else:
                    events = receiver.poll(now)  # a quiet line: the inter-byte timeout
                if events:
                    self._deliver(events)
        except Exception as exc:  # the port failed (the simulator went away, the device was unplugged)
            if not self._stop.is_set():
                self.error = exc
        finally:
            with self._cond:
                self._closed = True
                self._cond.notify_all()

    def _deliver(self, events: list) -> None:
        now = time.monotonic()
        new = []
        with self._cond:
            for message in events:
                if isinstance(message, m.FlowControl):
                    self.may_send = bool(message.may_send)
                elif isinstance(message, m.StateReport):
                    self.last_state = message
                received = Received(self._count, now, message)
                self._count += 1
                self._history.append(received)
                new.append(received)
            self._cond.notify_all()
        if self.on_message is not None:
            for received in new:
                self.on_message(received)

    def raw_bytes(self) -> bytes:
        """Every byte received so far (only with ``keep_raw``)."""
        if self._raw is None:
            raise RuntimeError("BridgeClient(keep_raw=True) keeps the raw bytes")
        with self._cond:
            return bytes(self._raw)

    @property
    def cursor(self) -> int:
        """The index the next frame received will have (a mark for :meth:`wait_for`)."""
        with self._cond:
            return self._count

    def received(self, since: int = 0) -> list[Received]:
        """The frames received from index ``since`` on (those still in the history)."""
        with self._cond:
            first = self._count - len(self._history)
            return list(itertools.islice(self._history, max(0, since - first), None))

    def messages(self, kind: type | tuple[type, ...] = object, since: int = 0) -> list:
        """The messages of type ``kind`` received from index ``since`` on."""
        return [r.message for r in self.received(since) if isinstance(r.message, kind)]

    def wait_for(self, predicate: Callable[[object], bool], timeout: float, since: int | None = None,
                 what: str = "a matching frame") -> Received:
        """The first frame from index ``since`` (default: from now) whose message satisfies ``predicate``.

        Raises
        ------
        TimeoutError
            Nothing matched within ``timeout`` wall seconds.
        LinkClosed
            The port failed or the client was closed first.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            index = self._count if since is None else since
            while True:
                first = self._count - len(self._history)
                if index < first:
                    index = first
                while index < self._count:
                    received = self._history[index - first]
                    index += 1
                    if predicate(received.message):
                        return received
                if self._closed:
                    raise LinkClosed(f"link closed while waiting for {what}"
                                     + (f": {self.error}" if self.error else ""))
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no {what} within {timeout:g} s")
                self._cond.wait(left)

    def wait_for_type(self, kind: type, timeout: float, since: int | None = None):
        """The next message of type ``kind`` (see :meth:`wait_for`)."""
        return self.wait_for(lambda msg: isinstance(msg, kind), timeout, since, kind.__name__).message

    def wait_for_state(self, predicate: Callable[[m.StateReport], bool], timeout: float,
                       since: int | None = None, what: str = "a matching state") -> m.StateReport:
        """The next state message satisfying ``predicate``."""
        return self.wait_for(lambda msg: isinstance(msg, m.StateReport) and predicate(msg),
                             timeout, since, what).message

    def wait_may_send(self, timeout: float) -> None:
        """Return once the last flow-control flag says the buffer has room (None counts as room)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.may_send is False:
                if self._closed:
                    raise LinkClosed("link closed while waiting for flow control")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"flow control stayed 0 for {timeout:g} s")
                self._cond.wait(left)

    # -- sending ----------------------------------------------------------------------------------
    def send_raw(self, data: bytes) -> None:
        """Write bytes as they are (garbage, hand-made frames)."""
        with self._write_lock:
            self.port.write(data)

    def send(self, message: m.PcMessage) -> None:
        """Encode and write one frame (no waiting)."""
        self.send_raw(encode(message))

    def next_token(self) -> int:
        """A fresh PING token (1, 2, 3, ...)."""
        return next(self._tokens) & 0x7FFFFFFF

    def request(self, command: m.Command, timeout: float = 5.0) -> m.Ack | m.ErrorReport:
        """Send ``command`` and return its ack or the error that refuses it (see :func:`answers`)."""
        mark = self.cursor
        self.send(command)
        return self.wait_for(lambda msg: answers(command, msg), timeout, mark,
                             f"answer to {type(command).__name__}").message

    def ping(self, token: int | None = None, timeout: float = 5.0) -> m.PingAck | m.ErrorReport:
        """PING with ``token`` (default: a fresh one) and return its ack."""
        return self.request(m.Ping(self.next_token() if token is None else token), timeout)

    def send_waypoint(self, waypoint: m.GeoWaypoint | m.CartesianWaypoint, timeout: float = 10.0,
                      respect_flow: bool = True) -> m.ErrorReport | None:
        """Send one waypoint; None if the DSP queued it, else its refusal (error 7, 10, or 24 after a crash).

        Waits (up to ``timeout``) until flow control allows it, unless
        ``respect_flow`` is false; then a PING barrier tells the outcome.
        """
        deadline = time.monotonic() + timeout
        frame_type = FrameType.GEO_WAYPOINT if isinstance(waypoint, m.GeoWaypoint) else FrameType.CARTESIAN_WAYPOINT
        if respect_flow:
            self.wait_may_send(timeout)
        with self._write_lock:
            token = BARRIER_TOKEN_BASE + (self._barriers_sent & 0x0FFFFFFF)
            self._barriers_sent += 1
        mark = self.cursor
        with self._write_lock:
            self.port.write(encode(waypoint) + encode(m.Ping(token)))
        barrier = m.Ping(token)
        ack = self.wait_for(lambda msg: answers(barrier, msg) and isinstance(msg, m.Ack),
                            max(0.0, deadline - time.monotonic()), mark, "the waypoint's PING barrier")
        for r in self.received(mark):
            if r.index >= ack.index:
                break
            if isinstance(r.message, m.ErrorReport) and (r.message.code in (7, 10) or (
                    r.message.code == 24 and r.message.detail == frame_type)):
                return r.message
        return None

    def is_barrier(self, message) -> bool:
        """Whether ``message`` is the ack of a PING barrier :meth:`send_waypoint` sent."""
        return (isinstance(message, m.PingAck)
                and 0 <= message.token - BARRIER_TOKEN_BASE < min(self._barriers_sent, 0x10000000))

    def send_waypoints(self, waypoints: Iterable, timeout: float = 30.0) -> int:
        """Send waypoints in order, respecting flow control, retrying any the DSP found full.

        Returns how many were sent. Raises ``ValueError`` for a waypoint the DSP
        refuses as invalid (error 10).
        """
        sent = 0
        for waypoint in waypoints:
            while True:
                refusal = self.send_waypoint(waypoint, timeout)
                if refusal is None:
                    break
                if refusal.code == 10:
                    raise ValueError(f"the DSP refused waypoint {waypoint} (error 10)")
            sent += 1
        return sent
