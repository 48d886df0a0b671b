"""Payload layouts compiled from the ``"wire"`` metadata of the message dataclasses.

Private to the codec: the encoder and the receiver both read the layouts from
here, so each payload is described once (in ``messages.py``) and compiled once.
"""

from __future__ import annotations

import dataclasses
import operator
import struct
from dataclasses import dataclass
from typing import Any, Callable

from .frames import ALL_STATE_GROUPS, STATE_GROUP_ORDER
from .messages import STATE_GROUP_CLASSES, StateReport

__all__ = ["Layout", "layout_of", "StatePlan", "STATE_PLANS", "STATE_GROUP_ATTRS", "check_field"]

_FORMAT = {"u8": "B", "u16": "H", "i16": "h", "u32": "I", "i32": "i", "f32": "f"}
_INT_RANGE = {
    "u8": (0, 0xFF),
    "u16": (0, 0xFFFF),
    "i16": (-0x8000, 0x7FFF),
    "u32": (0, 0xFFFF_FFFF),
    "i32": (-0x8000_0000, 0x7FFF_FFFF),
}


@dataclass(frozen=True)
class Layout:
    """The wire layout of one message or group class: field names, wire types, compiled struct."""

    cls: type
    names: tuple[str, ...]
    wire_types: tuple[str, ...]
    struct: struct.Struct
    get: Callable[[Any], tuple]
    """``get(obj)`` is the tuple of field values in wire order."""

    @property
    def size(self) -> int:
        """Payload bytes of these fields."""
        return self.struct.size


_LAYOUTS: dict[type, Layout] = {}


def layout_of(cls: type) -> Layout:
    """The (cached) layout of a message dataclass whose fields all carry a wire type."""
    try:
        return _LAYOUTS[cls]
    except KeyError:
        pass
    fields = dataclasses.fields(cls)
    names = tuple(f.name for f in fields)
    wire_types = tuple(f.metadata["wire"] for f in fields)
    st = struct.Struct("<" + "".join(_FORMAT[w] for w in wire_types))
    if len(names) == 0:
        get = lambda obj: ()  # noqa: E731
    elif len(names) == 1:
        one = operator.attrgetter(names[0])
        get = lambda obj: (one(obj),)  # noqa: E731
    else:
        get = operator.attrgetter(*names)
    lay = Layout(cls, names, wire_types, st, get)
    _LAYOUTS[cls] = lay
    return lay


def check_field(owner: str, name: str, wire_type: str, value: Any) -> None:
    """Raise TypeError/ValueError with a clear message if ``value`` does not fit ``wire_type``."""
    if wire_type == "f32":
        try:
            struct.pack("<f", value)
        except OverflowError:
            raise ValueError(
                f"{owner}.{name} = {value!r} does not fit f32 (|x| <= 3.4028235e38, or inf/nan)"
            ) from None
        except struct.error:
            raise TypeError(f"{owner}.{name} must be a real number (f32), got {value!r}") from None
        return
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{owner}.{name} must be an integer ({wire_type}), got {value!r}") from None
    lo, hi = _INT_RANGE[wire_type]
    if not lo <= v <= hi:
        raise ValueError(f"{owner}.{name} = {v} does not fit {wire_type} ({lo}..{hi})")


STATE_GROUP_ATTRS: tuple[tuple[int, str, type], ...] = tuple(
    (int(bit), name, cls)
    for bit, name, cls in zip(
        STATE_GROUP_ORDER,
        [f.name for f in dataclasses.fields(StateReport)][2:],
        STATE_GROUP_CLASSES.values(),
    )
)
"""``(bit, StateReport attribute, record class)`` for each group, in bit order."""


@dataclass(frozen=True)
class StatePlan:
    """How a state payload with one mask is laid out."""

    mask: int
    struct: struct.Struct
    """``mask u16, dsp_time u32``, then the fields of the groups present."""
    groups: tuple[tuple[int, type, int], ...]
    """``(index in StateReport's group tuple, record class, field count)`` of each group present."""


def _plan(mask: int) -> StatePlan:
    fmt = "<HI"
    groups = []
    for index, (bit, _name, cls) in enumerate(STATE_GROUP_ATTRS):
        if mask & bit:
            lay = layout_of(cls)
            fmt += lay.struct.format[1:]
            groups.append((index, cls, len(lay.names)))
    return StatePlan(mask, struct.Struct(fmt), tuple(groups))


STATE_PLANS: dict[int, StatePlan] = {mask: _plan(mask) for mask in range(ALL_STATE_GROUPS + 1)}
"""The plan of every valid mask (0x00..0xFF)."""
