"""The MAVLink command protocol: COMMAND_LONG and COMMAND_INT as one :class:`Command`, retries executed once.

A ground station that gets no COMMAND_ACK sends the command again (MAVSDK
raises ``confirmation``, pymavlink-based tools often do not). The vehicle
must not execute it twice -- a second NAV_TAKEOFF would be refused while
the first one climbs -- so :class:`CommandDeduplicator` remembers, per peer
and source, the last result of each command: the same command with the same
parameters within :data:`RETRY_WINDOW_S` of wall time is answered with the
remembered ACK. Any other command that acts on the vehicle from that source
ends the window, so "take off, land, take off" runs all three.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .dialect import mavlink as mav

__all__ = ["Command", "CommandDeduplicator", "Refused", "RETRY_WINDOW_S", "QUERIES", "ack", "ACCEPTED", "DENIED",
           "TEMPORARILY_REJECTED", "UNSUPPORTED", "FAILED"]

ACCEPTED = mav.MAV_RESULT_ACCEPTED
DENIED = mav.MAV_RESULT_DENIED
TEMPORARILY_REJECTED = mav.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mav.MAV_RESULT_UNSUPPORTED
FAILED = mav.MAV_RESULT_FAILED

RETRY_WINDOW_S = 3.0
"""A command repeated within this long (wall time) is a retry."""

QUERIES = frozenset({
    mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_GET_MESSAGE_INTERVAL,
    mav.MAV_CMD_GET_HOME_POSITION, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    mav.MAV_CMD_REQUEST_PROTOCOL_VERSION,
})
"""Commands that only ask for something: they do not end another command's retry window."""


class Refused(Exception):
    """A request refused: its MAV_RESULT and the reason told to the ground station (STATUSTEXT)."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


@dataclass(frozen=True)
class Command:
    """One command, from either message. ``frame`` is None for COMMAND_LONG.

    ``params`` are param1..param7 as floats; for COMMAND_INT param5/param6
    are the integer x/y (1e-7 degree in global frames) and param7 is z.
    """

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None
    confirmation: int
    sysid: int
    compid: int

    @classmethod
    def from_message(cls, msg) -> "Command":
        if msg.get_type() == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            return cls(msg.command, tuple(float(p) for p in params), msg.frame, 0,
                       msg.get_srcSystem(), msg.get_srcComponent())
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        return cls(msg.command, tuple(float(p) for p in params), None, msg.confirmation,
                   msg.get_srcSystem(), msg.get_srcComponent())

    def p(self, index: int) -> float:
        """Parameter ``index`` (1..7)."""
        return self.params[index - 1]

    def lat_lon_deg(self) -> tuple[float, float]:
        """param5/param6 as degrees (NaN if not given; COMMAND_INT's x/y are 1e-7 degree)."""
        lat, lon = self.params[4], self.params[5]
        if self.frame is not None:
            if self.frame in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                              mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT):
                if lat == 0 and lon == 0:
                    return math.nan, math.nan
                return lat / 1e7, lon / 1e7
            return math.nan, math.nan
        return lat, lon

    def key(self) -> tuple:
        # NaN never equals NaN: compare parameters through their repr
        return self.command, tuple(repr(p) for p in self.params), self.frame


def ack(cmd: Command, result: int):
    """The COMMAND_ACK for ``cmd``, addressed to its sender."""
    return mav.MAVLink_command_ack_message(cmd.command, result, 0, 0, cmd.sysid, cmd.compid)


class CommandDeduplicator:
    """Remembers recent results so a retried command is acknowledged, not executed again."""

    def __init__(self, window_s: float = RETRY_WINDOW_S) -> None:
        self.window_s = window_s
        self._recent: dict[tuple, dict[int, tuple[tuple, int, float]]] = {}
        self.retries = 0

    def retry_result(self, peer, cmd: Command, now: float) -> int | None:
        """The remembered result if ``cmd`` is a retry, else None."""
        entry = self._recent.get((peer, cmd.sysid, cmd.compid), {}).get(cmd.command)
        if entry is None:
            return None
        key, result, at = entry
        if key == cmd.key() and now - at <= self.window_s:
            self.retries += 1
            return result
        return None

    def remember(self, peer, cmd: Command, result: int, now: float) -> None:
        source = (peer, cmd.sysid, cmd.compid)
        recent = self._recent.setdefault(source, {})
        if cmd.command not in QUERIES:
            for other in [c for c in recent if c != cmd.command and c not in QUERIES]:
                del recent[other]
        recent[cmd.command] = (cmd.key(), result, now)

    def forget_peer(self, peer) -> None:
        for source in [s for s in self._recent if s[0] == peer]:
            del self._recent[source]
