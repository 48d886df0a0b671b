"""Sans-IO receiver of DSP frames (the ``procesa_caracter_del_PC`` of either side).

``Receiver(Direction.PC_TO_DSP)`` is the simulator's side: it decodes commands and
waypoints. ``Receiver(Direction.DSP_TO_PC)`` is the Bridge side: it decodes acks,
flow control, error reports and state. Usage, h11 style::

    rx = Receiver(Direction.PC_TO_DSP)
    rx.receive_data(chunk, now_s)     # any number of bytes, any split, and when they had arrived
    while (event := rx.next_event()) is not NEED_DATA:
        ...                           # a message, or a FrameError

or ``events = rx.feed(chunk, now_s)``; and ``events = rx.poll(now_s)`` whenever a
read finds the line quiet. There is no IO here; ``b""`` is not
end-of-stream (a serial line has none), just nothing.

Time is passed in, never read
-----------------------------
The spec's inter-byte timeout needs wall time, which the caller supplies (so
the receiver stays testable with any clock, and a capture can be decoded
offline with none): ``receive_data(chunk, now_s)`` says the bytes had
arrived by ``now_s``; ``poll(now_s)`` says no byte has arrived since the last
chunk, up to ``now_s``. A frame that has started and whose last byte arrived
more than :data:`INTER_BYTE_TIMEOUT_S` (50 ms) before a ``poll`` is abandoned:
``FrameError(3, type)`` -- detail 0 if only its ``STX`` was in -- with
``timed_out`` set, and hunting resumes at the byte right after its ``STX``,
exactly as after a checksum mismatch, so a good frame the bogus one had
swallowed is decoded at that poll. Frames found in those old bytes that are
incomplete are abandoned at the same poll (no byte has come for them
either). Only ``poll`` abandons: bytes handed to ``receive_data`` continue the
frame whatever their time, because a reader that was not scheduled for a
while cannot tell a gap on the line from its own lateness; a poll can (it
reports a quiet line). A receiver fed without times (``now_s`` None) never
times a frame out.

Outcomes, per the spec's "Each completed frame yields exactly one outcome"
--------------------------------------------------------------------------
The receiver hunts for ``STX``, reads ``type`` and ``len``, then waits until the
whole frame (``len`` payload bytes and the checksum) is in. Only then is the frame
judged, in this order:

1. checksum wrong -> ``FrameError(1, 0)``, and hunting resumes at the byte right
   after this frame's ``STX`` (so a good frame inside the broken one's bytes is
   still found);
2. type byte not one of this direction's types -> ``FrameError(2, type)``;
3. payload length wrong for the type -> ``FrameError(3, type)``; for ``C`` and
   ``A`` frames: empty payload -> ``FrameError(3, type)``, unknown command code
   -> ``FrameError(4, code)``, length wrong for a known code ->
   ``FrameError(3, code)``; for ``S`` frames the length must match the mask,
   and a mask with unknown group bits is ``FrameError(3, 'S')`` too (its length
   cannot be checked, nor its groups read);
4. otherwise the decoded message.

After a frame with a good checksum (cases 2-4) hunting resumes after its
checksum byte: the whole frame is consumed, so bytes inside it are never
re-read as frames. Bytes outside a frame are skipped silently.

Error 2 is deliberately reported only after the full frame has been read and
its checksum found good, never as soon as the type byte is seen: the ``len``
byte is needed anyway to know where the frame ends, and judging a frame before
its checksum proves it is one would turn every stray ``'$'`` in line noise into
a spurious "unknown frame type", and would resume hunting inside a real frame
of a type this side does not know. A ``'$'`` in noise therefore opens a frame
that waits for up to 256 further bytes; the inter-byte timeout bounds that
wait to 50 ms of a quiet line, and no good frame is lost by it.

One decoding check goes beyond framing: a flow-control byte other than 0 or 1
is ``FrameError(6, 'F')`` (value out of range), since ``may_send`` is a bool.

Memory: the receiver keeps at most one incomplete frame (< 259 bytes) plus the
events not yet taken with :meth:`Receiver.next_event`.
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass
from typing import Callable, Final, Union

from sitl.core.errors import DspError, ErrorCode, describe

from . import messages as m
from ._layout import STATE_PLANS, layout_of
from .frames import STATE_GROUP_ORDER, STX, FrameType

__all__ = ["Direction", "Receiver", "FrameError", "NEED_DATA", "NeedData", "Event", "INTER_BYTE_TIMEOUT_S"]

INTER_BYTE_TIMEOUT_S: Final = 0.050
"""A started frame whose last byte is older than this (wall seconds) is abandoned (``dsp-protocol.md``).

A property of the line, not of the simulation: it does not scale with the speed-up.
"""


class Direction(enum.Enum):
    """Which way the frames a :class:`Receiver` decodes travel."""

    PC_TO_DSP = "pc_to_dsp"
    """Commands and waypoints: the simulator's (DSP's) receiver."""
    DSP_TO_PC = "dsp_to_pc"
    """Acks, flow control, errors, state: the Bridge Module's receiver."""


@dataclass(frozen=True, slots=True)
class FrameError:
    """A received frame refused by the framing layer: error ``code`` (1..4, or 6) and ``detail``.

    This is the remote peer's fault (line noise or a bad sender), reported as an
    event, never raised. The DSP side answers it with an ``E`` frame
    (:meth:`to_error_report`).
    """

    code: ErrorCode
    detail: int = 0
    timed_out: bool = False
    """The frame was abandoned by the inter-byte timeout (always error 3), not judged whole."""

    @property
    def reason(self) -> str:
        """The meaning of ``code`` (and, for a timed-out frame, why it was abandoned)."""
        if self.timed_out:
            return (f"frame abandoned: no byte for {INTER_BYTE_TIMEOUT_S * 1e3:g} ms inside it "
                    "(inter-byte timeout)")
        return describe(self.code)

    def to_error_report(self) -> m.ErrorReport:
        """The ``E`` frame message reporting this error to the peer."""
        return m.ErrorReport(int(self.code), self.detail)

    def to_dsp_error(self) -> DspError:
        """This error as the vehicle's refusal type."""
        return DspError(self.code, self.detail)


@enum.unique
class NeedData(enum.Enum):
    """Type of the :data:`NEED_DATA` sentinel."""

    NEED_DATA = "NEED_DATA"

    def __repr__(self) -> str:
        return "NEED_DATA"


NEED_DATA: Final = NeedData.NEED_DATA
"""Returned by :meth:`Receiver.next_event` when no complete event is buffered."""

Event = Union[m.Message, FrameError]
"""What :meth:`Receiver.next_event` returns besides :data:`NEED_DATA`."""

# A decoder turns a checksum-valid frame into its one outcome:
# decoder(buffer, payload offset, payload length) -> Event.
Decoder = Callable[[bytes, int, int], Event]

_CHECKSUM_ERROR = FrameError(ErrorCode.CHECKSUM, 0)


def _fixed_decoder(cls: type, frame_type: int) -> Decoder:
    lay = layout_of(cls)
    size = lay.size
    unpack_from = lay.struct.unpack_from
    bad_length = FrameError(ErrorCode.BAD_LENGTH, int(frame_type))

    def decode_fixed(buf: bytes, off: int, n: int) -> Event:
        if n != size:
            return bad_length
        return cls(*unpack_from(buf, off))

    return decode_fixed


def _coded_decoder(classes: dict, frame_type: int) -> Decoder:
    """A decoder of ``C``/``A`` frames: ``code: u8`` then the payload of that code."""
    table = {}
    for code, cls in classes.items():
        lay = layout_of(cls)
        # Frozen and field-less: one shared instance is as good as a new one.
        singleton = cls() if not lay.names else None
        table[int(code)] = (cls, 1 + lay.size, lay.struct.unpack_from, singleton, FrameError(ErrorCode.BAD_LENGTH, int(code)))
    empty = FrameError(ErrorCode.BAD_LENGTH, int(frame_type))

    def decode_coded(buf: bytes, off: int, n: int) -> Event:
        if n == 0:
            return empty
        code = buf[off]
        entry = table.get(code)
        if entry is None:
            return FrameError(ErrorCode.UNKNOWN_COMMAND, code)
        cls, size, unpack_from, singleton, bad_length = entry
        if n != size:
            return bad_length
        if singleton is not None:
            return singleton
        return cls(*unpack_from(buf, off + 1))

    return decode_coded


_FLOW_BAD_LENGTH = FrameError(ErrorCode.BAD_LENGTH, int(FrameType.FLOW_CONTROL))
_FLOW_BAD_VALUE = FrameError(ErrorCode.VALUE_OUT_OF_RANGE, int(FrameType.FLOW_CONTROL))
_FLOW_CONTROL = (m.FlowControl(False), m.FlowControl(True))


def _decode_flow_control(buf: bytes, off: int, n: int) -> Event:
    if n != 1:
        return _FLOW_BAD_LENGTH
    flag = buf[off]
    if flag > 1:
        return _FLOW_BAD_VALUE
    return _FLOW_CONTROL[flag]


_STATE_BAD_LENGTH = FrameError(ErrorCode.BAD_LENGTH, int(FrameType.STATE))
_STATE_DECODE = {
    mask: (plan.struct.size, plan.struct.unpack_from, plan.groups) for mask, plan in STATE_PLANS.items()
}


def _decode_state(buf: bytes, off: int, n: int) -> Event:
    if n < 2:
        return _STATE_BAD_LENGTH
    mask = buf[off] | buf[off + 1] << 8
    entry = _STATE_DECODE.get(mask)
    if entry is None or n != entry[0]:
        return _STATE_BAD_LENGTH
    _size, unpack_from, groups = entry
    values = unpack_from(buf, off)
    records: list = [None] * len(STATE_GROUP_ORDER)  # StateReport's groups, in bit order
    i = 2
    for index, cls, count in groups:
        records[index] = cls(*values[i : i + count])
        i += count
    return m.StateReport(mask, values[1], *records)


_DECODERS: dict[Direction, dict[int, Decoder]] = {
    Direction.PC_TO_DSP: {
        FrameType.COMMAND: _coded_decoder(m.COMMAND_CLASSES, FrameType.COMMAND),
        FrameType.GEO_WAYPOINT: _fixed_decoder(m.GeoWaypoint, FrameType.GEO_WAYPOINT),
        FrameType.CARTESIAN_WAYPOINT: _fixed_decoder(m.CartesianWaypoint, FrameType.CARTESIAN_WAYPOINT),
    },
    Direction.DSP_TO_PC: {
        FrameType.ACK: _coded_decoder(m.ACK_CLASSES, FrameType.ACK),
        FrameType.FLOW_CONTROL: _decode_flow_control,
        FrameType.ERROR: _fixed_decoder(m.ErrorReport, FrameType.ERROR),
        FrameType.STATE: _decode_state,
    },
}


class Receiver:
    """Decodes one direction's frames from bytes pushed in any split.

    Parameters
    ----------
    direction
        :attr:`Direction.PC_TO_DSP` (the simulator's side) or
        :attr:`Direction.DSP_TO_PC` (the Bridge side). A frame of a type the
        direction does not carry is error 2.
    """

    __slots__ = ("_direction", "_decoders", "_tail", "_events", "_last_byte_s")

    def __init__(self, direction: Direction):
        if not isinstance(direction, Direction):
            raise TypeError(f"direction must be a Direction, got {direction!r}")
        self._direction = direction
        # Keys as plain ints: a dict lookup with an int hashes faster than via IntEnum.
        self._decoders = {int(t): d for t, d in _DECODERS[direction].items()}
        self._tail = b""  # bytes of the frame being received, from its STX; < MAX_FRAME
        self._events: deque[Event] = deque()
        self._last_byte_s: float | None = None  # when the tail's last byte had arrived; None: unknown

    @property
    def direction(self) -> Direction:
        """The direction this receiver decodes."""
        return self._direction

    @property
    def pending_bytes(self) -> int:
        """Bytes held of a frame not yet complete (0..258)."""
        return len(self._tail)

    @property
    def deadline_s(self) -> float | None:
        """When the incomplete frame times out if no byte comes (a poll after it abandons it).

        None when no frame is pending or its bytes came without a time.
        """
        if not self._tail or self._last_byte_s is None:
            return None
        return self._last_byte_s + INTER_BYTE_TIMEOUT_S

    def reset(self) -> None:
        """Forget the incomplete frame and every event not yet taken (e.g. after reopening the port)."""
        self._tail = b""
        self._events.clear()
        self._last_byte_s = None

    def receive_data(self, data: bytes, now_s: float | None = None) -> None:
        """Push received bytes; complete frames become events for :meth:`next_event`.

        ``now_s`` is when the bytes had arrived, in seconds of the caller's
        wall clock (the one it passes to :meth:`poll`); None if unknown, and a
        frame whose last byte came without a time is never timed out.
        """
        if not data:
            return
        if type(data) is not bytes:
            data = memoryview(data).tobytes()  # not bytes(data): bytes(5) would be five zeros
        self._scan(self._tail + data if self._tail else data)
        self._last_byte_s = now_s

    def poll(self, now_s: float) -> list[Event]:
        """The line has been quiet up to ``now_s``: apply the inter-byte timeout; return every event now complete.

        If a frame has started and its last byte arrived more than
        :data:`INTER_BYTE_TIMEOUT_S` before ``now_s``, it is abandoned with
        ``FrameError(3, type, timed_out=True)`` and its bytes after the
        ``STX`` are hunted again, as after a checksum mismatch; any frame
        left incomplete among those old bytes is abandoned too. Call it
        whenever a read returns nothing; it costs nothing when no frame is
        pending.
        """
        last = self._last_byte_s
        if self._tail and last is not None and now_s - last > INTER_BYTE_TIMEOUT_S:
            while self._tail:
                stale = self._tail
                self._events.append(FrameError(ErrorCode.BAD_LENGTH, stale[1] if len(stale) > 1 else 0, True))
                self._tail = b""
                self._scan(stale[1:])
        return self._take_all()

    def _scan(self, buf: bytes) -> None:
        """Judge every complete frame in ``buf`` (the held tail and new bytes); hold the incomplete rest."""
        # Work in bulk on one bytes object: find() skips the bytes outside frames
        # in C, and a frame is judged once, when all of it is in, by one sum() of
        # its slice. Only an incomplete frame is carried over to the next call.
        n = len(buf)
        find = buf.find
        append = self._events.append
        decoders = self._decoders
        i = 0
        while True:
            j = find(STX, i)
            if j < 0:
                i = n
                break
            if j + 3 > n:  # type or len not in yet
                i = j
                break
            length = buf[j + 2]
            end = j + 4 + length
            if end > n:  # payload or checksum not in yet
                i = j
                break
            if sum(buf[j + 1 : end]) & 0xFF:
                append(_CHECKSUM_ERROR)
                i = j + 1  # the spec's resync: hunt again right after this STX
                continue
            frame_type = buf[j + 1]
            decoder = decoders.get(frame_type)
            if decoder is None:
                append(FrameError(ErrorCode.UNKNOWN_FRAME_TYPE, frame_type))
            else:
                append(decoder(buf, j + 3, length))
            i = end
        self._tail = buf[i:]

    def next_event(self) -> Event | NeedData:
        """The next decoded message or :class:`FrameError`, or :data:`NEED_DATA`."""
        if self._events:
            return self._events.popleft()
        return NEED_DATA

    def feed(self, data: bytes, now_s: float | None = None) -> list[Event]:
        """Push ``data`` (arrived by ``now_s``, see :meth:`receive_data`) and return every event now complete, in order."""
        self.receive_data(data, now_s)
        return self._take_all()

    def _take_all(self) -> list[Event]:
        events = list(self._events)
        self._events.clear()
        return events
