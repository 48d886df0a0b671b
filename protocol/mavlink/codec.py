"""MAVLink bytes <-> messages with pymavlink, sans IO: feed bytes, get messages; pack messages, get bytes.

A :class:`Decoder` turns what one peer sent into valid messages. UDP
datagrams are parsed each on its own (:meth:`Decoder.datagram`): a truncated
frame at the end of one datagram is dropped with it and never glues onto
the next. Streams (TCP, serial) keep the partial frame between reads
(:meth:`Decoder.stream`). Garbage, truncated frames, bad CRCs and unknown
message ids are counted in :class:`DecodeStats` and never raised: only
frames of known messages with a correct CRC come out, and only they count as
"valid MAVLink" for deciding whether a sender is a ground station.

An :class:`Encoder` packs messages from the vehicle (system ``--id``,
component 1) for one peer, with that peer's own sequence numbers.

Both take the vehicle's :class:`~protocol.mavlink.signing.Signing` and a
wall clock (Unix seconds, injected): with a key, every frame out is signed
and every message in says whether its signature was good (``_signed``, as
pymavlink sets it); unsigned and badly signed ones are counted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from .dialect import mavlink
from .signing import Signing, SigningParser, signing_timestamp

__all__ = ["Decoder", "DecodeStats", "Encoder", "MAX_STREAM_BUFFER", "fits_the_wire"]

MAX_STREAM_BUFFER = 4096
"""A stream's unparsed bytes are bounded (a MAVLink 2 frame is at most 280 bytes)."""

_HEADER_V1 = mavlink.HEADER_LEN_V1


@dataclass
class DecodeStats:
    """What a decoder has seen: valid messages, bad frames (garbage, CRC), unknown ids, bytes."""

    messages: int = 0
    bad: int = 0
    unknown: int = 0
    bytes: int = 0
    datagrams: int = 0
    unsigned: int = 0
    bad_signature: int = 0


def _accept_all(_mav, _msg_id) -> bool:
    return True  # the link decides what an unsigned message may do, not the parser


class Decoder:
    """Parses one peer's bytes (or one endpoint's datagrams) into valid MAVLink messages."""

    def __init__(self, signing: Signing | None = None, epoch: Callable[[], float] | None = None) -> None:
        self._signing = signing
        self._epoch = epoch
        self._mav = SigningParser(None) if signing is not None else mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._mav.signing.allow_unsigned_callback = _accept_all
        self.stats = DecodeStats()

    def _reset(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = _HEADER_V1 + 2
        mav.have_prefix_error = False

    def _sync_signing(self) -> None:
        signing, state = self._signing, self._mav.signing
        if signing.key != state.secret_key:
            state.secret_key = signing.key
            state.stream_timestamps.clear()
        if signing.key is not None:
            state.timestamp = max(state.timestamp, signing.initial_timestamp, signing_timestamp(self._epoch()))

    def _parse(self, data: bytes) -> list:
        self.stats.bytes += len(data)
        if self._signing is not None:
            self._sync_signing()
        try:
            parsed = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on a few malformed headers even when robust
            self.stats.bad += 1
            self._reset()
            return []
        out = []
        for msg in parsed:
            if isinstance(msg, mavlink.MAVLink_bad_data):
                self.stats.bad += 1
            elif isinstance(msg, mavlink.MAVLink_unknown):
                self.stats.unknown += 1
            else:
                self.stats.messages += 1
                if self._mav.signing.secret_key is not None and not msg._signed:
                    if msg._header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED:
                        self.stats.bad_signature += 1
                    else:
                        self.stats.unsigned += 1
                out.append(msg)
        return out

    def datagram(self, data: bytes) -> list:
        """The valid messages of one UDP datagram, parsed on its own."""
        self.stats.datagrams += 1
        self._reset()
        out = self._parse(data)
        self._reset()
        return out

    def stream(self, data: bytes) -> list:
        """The valid messages completed by ``data`` on a byte stream (partial frames kept)."""
        out = self._parse(data)
        mav = self._mav
        if len(mav.buf) - mav.buf_index > MAX_STREAM_BUFFER:
            self.stats.bad += 1
            self._reset()
        return out


class Encoder:
    """Packs the vehicle's messages for one peer (its own sequence numbers)."""

    def __init__(self, system_id: int, component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                 signing: Signing | None = None, epoch: Callable[[], float] | None = None, link_id: int = 0) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.signing.link_id = link_id & 0xFF
        self._signing = signing
        self._epoch = epoch
        self.messages = 0

    def encode(self, msg, mavlink1: bool = False) -> bytes:
        """The frame of ``msg`` (advances this peer's sequence number): MAVLink 2, or 1 for a MAVLink 1 peer.

        A message MAVLink 1 cannot carry (id above 255) encodes to ``b""`` for a MAVLink 1 peer.
        """
        mav = self._mav
        signing = self._signing
        key = signing.key if signing is not None else None
        if key is not None:
            state = mav.signing
            state.secret_key, state.sign_outgoing = key, True
            state.timestamp = max(state.timestamp + 1, signing.initial_timestamp, signing_timestamp(self._epoch()))
        else:
            mav.signing.sign_outgoing = False
        if mavlink1:
            if msg.id > 255:
                return b""
            frame = msg.pack(mav, force_mavlink1=True)
        else:
            frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self.messages += 1
        return bytes(frame)


_INT_RANGES = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
               "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
               "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
_INT_FIELDS: dict[type, tuple[tuple[str, int, int], ...]] = {}


def fits_the_wire(msg) -> bool:
    """Whether every integer field of ``msg`` is an int within its wire type's range.

    Always true of a decoded message; a message built in Python (a test, a
    tool in the same process) may carry anything, and is then not valid MAVLink.
    """
    cls = type(msg)
    checks = _INT_FIELDS.get(cls)
    if checks is None:
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        checks = _INT_FIELDS[cls] = tuple((name, *_INT_RANGES[kind]) for name, kind in types.items()
                                          if kind in _INT_RANGES and not lengths.get(name))
    for name, lo, hi in checks:
        value = getattr(msg, name, None)
        if not isinstance(value, int) or not lo <= value <= hi:
            return False
    return True
