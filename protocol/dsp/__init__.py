"""Sans-IO codec of the DSP serial protocol (PCComm v1, ``dsp-protocol.md``), both directions.

Bytes in, typed frozen-dataclass events out (:class:`Receiver`); messages in,
bytes out (:func:`encode`). No IO, no clock: the serial/pty transport is a thin
loop around these.

>>> from protocol.dsp import Direction, Receiver, Ping, PingAck, encode
>>> sim = Receiver(Direction.PC_TO_DSP)
>>> sim.feed(encode(Ping(0xDEADBEEF)))
[Ping(token=3735928559)]
>>> Receiver(Direction.DSP_TO_PC).feed(encode(PingAck(token=1, dsp_time_ms=1234)))
[PingAck(token=1, dsp_time_ms=1234)]
"""

from .encoder import encode
from .frames import (
    ALL_STATE_GROUPS,
    DEFAULT_STATE_MASK,
    DSP_TO_PC_TYPES,
    MAX_FRAME,
    MAX_PAYLOAD,
    MIN_FRAME,
    PC_TO_DSP_TYPES,
    STATE_GROUP_ORDER,
    STX,
    CommandCode,
    FrameType,
    StateGroup,
    checksum,
    encode_frame,
)
from .messages import (
    ACK_CLASSES,
    COMMAND_CLASSES,
    STATE_GROUP_CLASSES,
    Ack,
    AngularRates,
    Attitude,
    CartesianWaypoint,
    ClearWaypoints,
    ClearWaypointsAck,
    Command,
    DspMessage,
    ErrorReport,
    FlowControl,
    GeoWaypoint,
    Hover,
    HoverAck,
    Message,
    PcMessage,
    Ping,
    PingAck,
    Position,
    ReadPort,
    ReadPortAck,
    Resume,
    ResumeAck,
    Rotor,
    Servos,
    StateReport,
    StateTxOff,
    StateTxOffAck,
    StateTxOn,
    StateTxOnAck,
    Status,
    Health,
    Velocity,
    WritePort16,
    WritePort16Ack,
    WritePort32,
    WritePort32Ack,
)
from .receiver import INTER_BYTE_TIMEOUT_S, NEED_DATA, Direction, Event, FrameError, NeedData, Receiver

__all__ = [
    # framing
    "STX", "MIN_FRAME", "MAX_FRAME", "MAX_PAYLOAD", "FrameType", "PC_TO_DSP_TYPES", "DSP_TO_PC_TYPES",
    "CommandCode", "StateGroup", "STATE_GROUP_ORDER", "ALL_STATE_GROUPS", "DEFAULT_STATE_MASK",
    "checksum", "encode_frame",
    # PC -> DSP
    "Command", "WritePort16", "WritePort32", "ReadPort", "StateTxOn", "StateTxOff", "Hover", "Resume",
    "ClearWaypoints", "Ping", "GeoWaypoint", "CartesianWaypoint", "PcMessage", "COMMAND_CLASSES",
    # DSP -> PC
    "Ack", "WritePort16Ack", "WritePort32Ack", "ReadPortAck", "StateTxOnAck", "StateTxOffAck", "HoverAck",
    "ResumeAck", "ClearWaypointsAck", "PingAck", "ACK_CLASSES", "FlowControl", "ErrorReport",
    "Position", "Velocity", "Attitude", "AngularRates", "Rotor", "Servos", "Status", "Health", "STATE_GROUP_CLASSES",
    "StateReport", "DspMessage", "Message",
    # codec
    "encode", "Direction", "Receiver", "FrameError", "NEED_DATA", "NeedData", "Event", "INTER_BYTE_TIMEOUT_S",
]
