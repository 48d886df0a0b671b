"""Sans-IO receiver of DSP frames (the ``procesa_caracter_del_PC`` of either side).

``Receiver(Direction.PC_TO_DSP)`` is the simulator's side: it decodes commands and
waypoints. ``Receiver(Direction.DSP_TO_PC)`` is the Bridge side: it decodes acks,
flow control, error reports and state. Usage, h11 style::

    rx = Receiver(Direction.PC_TO_DSP)
    rx.receive_data(chunk)            # any number of bytes, any split
    while (event := rx.next_event()) is not NEED_DATA:
        ...                           # a message, or a FrameError

or ``events = rx.feed(chunk)``. There is no IO and no clock here; ``b""`` is not
end-of-stream (a serial line has none), just nothing.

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
of a type this side does not know. The cost is that a ``'$'`` in noise makes the
receiver wait for up to 256 further bytes before it can report error 1 and
re-scan them; no good frame is lost by that, only delayed.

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

__all__ = ["Direction", "Receiver", "FrameError", "NEED_DATA", "NeedData", "Event"]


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

    @property
    def reason(self) -> str:
        """The meaning of ``code``."""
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

    __slots__ = ("_direction", "_decoders", "_tail", "_events")

    def __init__(self, direction: Direction):
        if not isinstance(direction, Direction):
            raise TypeError(f"direction must be a Direction, got {direction!r}")
        self._direction = direction
        # Keys as plain ints: a dict lookup with an int hashes faster than via IntEnum.
        self._decoders = {int(t): d for t, d in _DECODERS[direction].items()}
        self._tail = b""  # bytes of the frame being received, from its STX; < MAX_FRAME
        self._events: deque[Event] = deque()

    @property
    def direction(self) -> Direction:
        """The direction this receiver decodes."""
        return self._direction

    @property
    def pending_bytes(self) -> int:
        """Bytes held of a frame not yet complete (0..258)."""
        return len(self._tail)

    def reset(self) -> None:
        """Forget the incomplete frame and every event not yet taken (e.g. after reopening the port)."""
        self._tail = b""
        self._events.clear()

    def receive_data(self, data: bytes) -> None:
        """Push received bytes; complete frames become events for :meth:`next_event`."""
        if not data:
            return
        # Work in bulk on one bytes object: find() skips the bytes outside frames
        # in C, and a frame is judged once, when all of it is in, by one sum() of
        # its slice. Only an incomplete frame is carried over to the next call.
        if type(data) is not bytes:
            data = memoryview(data).tobytes()  # not bytes(data): bytes(5) would be five zeros
        buf = self._tail + data if self._tail else data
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

    def feed(self, data: bytes) -> list[Event]:
        """Push ``data`` and return every event now complete, in order."""
        self.receive_data(data)
        events = list(self._events)
        self._events.clear()
        return events
