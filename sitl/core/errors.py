"""The DSP's error codes (``dsp-protocol.md``, "Error codes") and the refusal type.

Every refusal the DSP makes -- a broken frame, a bad command, an impossible
request -- is one :class:`DspError`: a code from :class:`ErrorCode` (or any code
from 11 to 300 for injected DSP faults) plus a 16-bit ``detail`` naming the
offending frame type, command code or port. The vehicle raises it; each
transport reports it on its own channel (an ``E`` frame, a STATUSTEXT) and in
the log.
"""

from __future__ import annotations

import enum

__all__ = ["ErrorCode", "DspError", "describe"]


class ErrorCode(enum.IntEnum):
    """Error codes 1..10 and 20..24 of the DSP protocol; the rest of 11..300 is reserved for DSP faults."""

    CHECKSUM = 1
    UNKNOWN_FRAME_TYPE = 2
    BAD_LENGTH = 3
    UNKNOWN_COMMAND = 4
    UNKNOWN_PORT = 5
    VALUE_OUT_OF_RANGE = 6
    BUFFER_FULL = 7
    TAKEOFF_REFUSED = 8
    LANDING_REFUSED = 9
    BAD_WAYPOINT = 10
    FAULT_DETECTED = 20
    FAULT_CLEARED = 21
    FAILSAFE_ENGAGED = 22
    CRASHED = 23
    REFUSED_CRASHED = 24


_MEANINGS = {
    ErrorCode.CHECKSUM: "checksum mismatch",
    ErrorCode.UNKNOWN_FRAME_TYPE: "unknown frame type",
    ErrorCode.BAD_LENGTH: "payload length wrong for the frame type or command",
    ErrorCode.UNKNOWN_COMMAND: "unknown command",
    ErrorCode.UNKNOWN_PORT: "unknown virtual port",
    ErrorCode.VALUE_OUT_OF_RANGE: "value out of range",
    ErrorCode.BUFFER_FULL: "waypoint buffer full: waypoint refused",
    ErrorCode.TAKEOFF_REFUSED: "take-off refused: not on the ground",
    ErrorCode.LANDING_REFUSED: "landing refused: not flying",
    ErrorCode.BAD_WAYPOINT: "waypoint refused: coordinates not finite or out of range",
    ErrorCode.FAULT_DETECTED: "fault detected",
    ErrorCode.FAULT_CLEARED: "fault cleared",
    ErrorCode.FAILSAFE_ENGAGED: "failsafe engaged",
    ErrorCode.CRASHED: "crashed: touchdown faster than the crash speed, or tilt beyond the crash angle",
    ErrorCode.REFUSED_CRASHED: "command refused: the vehicle has crashed",
}


def describe(code: int) -> str:
    """A one-line meaning of an error code, for logs, STATUSTEXT and recordings."""
    try:
        return _MEANINGS[ErrorCode(code)]
    except ValueError:
        if 11 <= code <= 300:
            return f"DSP fault {code}"
        return f"non-DSP error {code}"


class DspError(Exception):
    """A refusal by the DSP: ``code`` (u16) and ``detail`` (u16), with a readable reason."""

    def __init__(self, code: int, detail: int = 0, reason: str | None = None):
        self.code = int(code)
        self.detail = int(detail)
        self.reason = reason or describe(self.code)
        super().__init__(f"DSP error {self.code} (detail {self.detail}): {self.reason}")

    def __reduce__(self):  # pickled by its fields (a campaign worker's refusal reaches the parent intact)
        return type(self), (self.code, self.detail, self.reason)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DspError) and (self.code, self.detail) == (other.code, other.detail)

    def __hash__(self) -> int:
        return hash((self.code, self.detail))
