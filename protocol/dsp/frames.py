"""Framing of the DSP serial protocol (PCComm v1): constants, checksum, ``encode_frame``.

A frame on the wire (both directions, ``dsp-protocol.md``, "Frame")::

    STX (0x24 '$') | type (1 ASCII letter) | len N (0..255) | payload (N bytes) | checksum

The checksum is chosen so that ``(type + len + payload bytes + checksum) % 256 == 0``;
``STX`` is not part of the sum. A frame is therefore 4..259 bytes long.

This module holds the one copy of every framing constant: frame types, command
codes, state-group bits and the default state mask. It does no IO.
"""

from __future__ import annotations

import enum

__all__ = [
    "STX",
    "HEADER_SIZE",
    "MAX_PAYLOAD",
    "MIN_FRAME",
    "MAX_FRAME",
    "FrameType",
    "PC_TO_DSP_TYPES",
    "DSP_TO_PC_TYPES",
    "CommandCode",
    "StateGroup",
    "STATE_GROUP_ORDER",
    "ALL_STATE_GROUPS",
    "DEFAULT_STATE_MASK",
    "checksum",
    "encode_frame",
]

STX = 0x24
"""Start-of-frame byte, ASCII ``'$'``."""

HEADER_SIZE = 3
"""``STX``, ``type`` and ``len``: the bytes before the payload."""

MAX_PAYLOAD = 255
"""The largest payload ``len`` can announce, in bytes."""

MIN_FRAME = HEADER_SIZE + 1
"""The shortest frame (empty payload), in bytes."""

MAX_FRAME = HEADER_SIZE + MAX_PAYLOAD + 1
"""The longest frame, in bytes (259)."""


class FrameType(enum.IntEnum):
    """The ``type`` byte of a frame: one ASCII letter."""

    # PC -> DSP
    COMMAND = ord("C")
    GEO_WAYPOINT = ord("G")
    CARTESIAN_WAYPOINT = ord("X")
    # DSP -> PC
    ACK = ord("A")
    FLOW_CONTROL = ord("F")
    ERROR = ord("E")
    STATE = ord("S")


PC_TO_DSP_TYPES = frozenset({FrameType.COMMAND, FrameType.GEO_WAYPOINT, FrameType.CARTESIAN_WAYPOINT})
"""Frame types the DSP accepts; any other type byte is error 2 at the DSP."""

DSP_TO_PC_TYPES = frozenset({FrameType.ACK, FrameType.FLOW_CONTROL, FrameType.ERROR, FrameType.STATE})
"""Frame types the PC accepts; any other type byte is error 2 at the PC."""


class CommandCode(enum.IntEnum):
    """The ``code: u8`` that starts the payload of a ``C`` (command) and an ``A`` (ack) frame."""

    PV_WRITE16 = 0x01
    PV_WRITE32 = 0x02
    PV_READ = 0x03
    STATE_TX_ON = 0x10
    STATE_TX_OFF = 0x11
    HOVER = 0x20
    RESUME = 0x21
    CLEAR_WAYPOINTS = 0x22
    PING = 0x30


class StateGroup(enum.IntFlag):
    """Bits of the state mask (virtual port 10000 and the ``mask`` of an ``S`` frame)."""

    POSITION = 0x0001
    VELOCITY = 0x0002
    ATTITUDE = 0x0004
    RATES = 0x0008
    ROTOR = 0x0010
    SERVOS = 0x0020
    STATUS = 0x0040
    HEALTH = 0x0080


STATE_GROUP_ORDER = (
    StateGroup.POSITION,
    StateGroup.VELOCITY,
    StateGroup.ATTITUDE,
    StateGroup.RATES,
    StateGroup.ROTOR,
    StateGroup.SERVOS,
    StateGroup.STATUS,
    StateGroup.HEALTH,
)
"""The groups in bit order, which is also their order in a state payload."""

ALL_STATE_GROUPS = 0x00FF
"""Every known group bit (bit 7: the health group); a mask with any other bit set is invalid."""

DEFAULT_STATE_MASK = 0x007F
"""The state mask at DSP start-up: the source's groups (all but health), so an old Bridge sees its frames."""


def checksum(frame_type: int, payload: bytes) -> int:
    """The checksum byte of a frame with this ``type`` byte and payload.

    It makes ``(type + len + sum(payload) + checksum) % 256 == 0``.
    """
    return -(frame_type + len(payload) + sum(payload)) & 0xFF


def encode_frame(frame_type: int, payload: bytes = b"") -> bytes:
    """The complete frame ``STX type len payload checksum`` for ``payload``.

    ``frame_type`` may be any byte 0..255, not only a known :class:`FrameType`,
    so that a test or an error injector can send frames the peer must refuse.

    Raises
    ------
    ValueError
        If ``frame_type`` is not a byte or the payload is longer than 255 bytes.
    """
    if not 0 <= frame_type <= 0xFF:
        raise ValueError(f"frame type must be a byte 0..255, got {frame_type!r}")
    n = len(payload)
    if n > MAX_PAYLOAD:
        raise ValueError(f"payload is {n} bytes; a frame carries at most {MAX_PAYLOAD}")
    cks = -(frame_type + n + sum(payload)) & 0xFF
    return bytes((STX, frame_type, n)) + bytes(payload) + bytes((cks,))
