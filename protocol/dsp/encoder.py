"""``encode(message) -> bytes``: one complete frame for any message, either direction.

The encoder is where local misuse is caught: a field that does not fit its wire
type raises ``ValueError`` (out of range) or ``TypeError`` (not a number of the
right kind), naming the message, the field and the value; nothing is sent
half-checked. A :class:`~protocol.dsp.messages.StateReport` must have a mask with
known bits only and exactly the groups its mask names.
"""

from __future__ import annotations

import struct
from typing import Any, Callable

from . import messages as m
from ._layout import STATE_GROUP_ATTRS, STATE_PLANS, check_field, layout_of
from .frames import ALL_STATE_GROUPS, STX, FrameType

__all__ = ["encode"]


def _finish(body: bytes) -> bytes:
    """Append the checksum to ``STX type len payload``."""
    # sum(type, len, payload) == sum(body) - STX
    return body + bytes(((STX - sum(body)) & 0xFF,))


def _fixed_encoder(cls: type, frame_type: int, code: int | None) -> Callable[[Any], bytes]:
    """An encoder for a message whose payload is ``[code] fields...`` of fixed size."""
    lay = layout_of(cls)
    prefix = b"" if code is None else bytes((code,))
    n = len(prefix) + lay.size
    header = bytes((STX, frame_type, n)) + prefix
    pack = lay.struct.pack
    get = lay.get

    def encode_fixed(message: Any) -> bytes:
        values = get(message)
        try:
            payload = pack(*values)
        except (struct.error, OverflowError):
            _diagnose(cls.__name__, lay.names, lay.wire_types, values)
            raise
        return _finish(header + payload)

    return encode_fixed


def _diagnose(owner: str, names: tuple[str, ...], wire_types: tuple[str, ...], values: tuple) -> None:
    for name, wire_type, value in zip(names, wire_types, values):
        check_field(owner, name, wire_type, value)


def _encode_flow_control(message: m.FlowControl) -> bytes:
    may_send = message.may_send
    if not (isinstance(may_send, bool) or (isinstance(may_send, int) and may_send in (0, 1))):
        raise ValueError(f"FlowControl.may_send must be a bool (or 0/1), got {may_send!r}")
    return _finish(bytes((STX, FrameType.FLOW_CONTROL, 1, int(may_send))))


def _encode_state(message: m.StateReport) -> bytes:
    mask = message.mask
    check_field("StateReport", "mask", "u16", mask)
    if mask & ~ALL_STATE_GROUPS:
        raise ValueError(
            f"StateReport.mask = 0x{mask:04X} has unknown group bits 0x{mask & ~ALL_STATE_GROUPS:04X}"
            f" (known: 0x{ALL_STATE_GROUPS:04X})"
        )
    values: list = [mask, message.dsp_time_ms]
    for bit, attr, cls in STATE_GROUP_ATTRS:
        group = getattr(message, attr)
        if mask & bit:
            if group is None:
                raise ValueError(f"StateReport.mask = 0x{mask:04X} sets bit 0x{bit:04X} but {attr} is None")
            if type(group) is not cls:
                raise TypeError(f"StateReport.{attr} must be a {cls.__name__}, got {group!r}")
            values.extend(layout_of(cls).get(group))
        elif group is not None:
            raise ValueError(f"StateReport.{attr} is given but mask = 0x{mask:04X} lacks bit 0x{bit:04X}")
    plan = STATE_PLANS[mask]
    try:
        payload = plan.struct.pack(*values)
    except (struct.error, OverflowError):
        check_field("StateReport", "dsp_time_ms", "u32", message.dsp_time_ms)
        for bit, attr, cls in STATE_GROUP_ATTRS:
            if mask & bit:
                lay = layout_of(cls)
                _diagnose(f"StateReport.{attr}", lay.names, lay.wire_types, lay.get(getattr(message, attr)))
        raise
    return _finish(bytes((STX, FrameType.STATE, len(payload))) + payload)


_ENCODERS: dict[type, Callable[[Any], bytes]] = {}
for _code, _cls in m.COMMAND_CLASSES.items():
    _ENCODERS[_cls] = _fixed_encoder(_cls, FrameType.COMMAND, _code)
for _code, _cls in m.ACK_CLASSES.items():
    _ENCODERS[_cls] = _fixed_encoder(_cls, FrameType.ACK, _code)
_ENCODERS[m.GeoWaypoint] = _fixed_encoder(m.GeoWaypoint, FrameType.GEO_WAYPOINT, None)
_ENCODERS[m.CartesianWaypoint] = _fixed_encoder(m.CartesianWaypoint, FrameType.CARTESIAN_WAYPOINT, None)
_ENCODERS[m.ErrorReport] = _fixed_encoder(m.ErrorReport, FrameType.ERROR, None)
_ENCODERS[m.FlowControl] = _encode_flow_control
_ENCODERS[m.StateReport] = _encode_state
del _code, _cls


def encode(message: m.Message) -> bytes:
    """The complete frame (``STX`` ... checksum) carrying ``message``.

    Parameters
    ----------
    message
        Any message of :mod:`protocol.dsp.messages`, either direction.

    Returns
    -------
    bytes
        4..259 bytes, ready to write to the line.

    Raises
    ------
    ValueError
        A field does not fit its wire type, or a state mask is invalid or does
        not match the groups present.
    TypeError
        ``message`` is not a protocol message, or a field is not a number of the
        right kind.

    Examples
    --------
    >>> from protocol.dsp import Hover, encode
    >>> encode(Hover()).hex(" ")
    '24 43 01 20 9c'
    """
    try:
        encoder = _ENCODERS[type(message)]
    except KeyError:
        raise TypeError(f"not a DSP protocol message: {message!r}") from None
    return encoder(message)
