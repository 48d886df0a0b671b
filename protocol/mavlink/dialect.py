"""The MAVLink dialect the transport speaks: pymavlink's MAVLink 2 ``common``.

``common`` carries everything the transport needs (the mission, command,
parameter and telemetry messages); ArduPilot's mode numbers, the only thing
``ardupilotmega`` would add, are listed in :mod:`protocol.mavlink.flavour`.
Messages of other dialects (e.g. ArduPilot's ``FENCE_FETCH_POINT``) arrive as
unknown message ids: counted and ignored, never an error.

``MAVLINK20=1`` is set before pymavlink loads so that any ``mavutil``
connection made in the same process (tests, tools) speaks MAVLink 2 as well.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink", "MAV_COMP_ID_AUTOPILOT1", "param_id_text", "NAN"]

MAV_COMP_ID_AUTOPILOT1 = mavlink.MAV_COMP_ID_AUTOPILOT1
NAN = float("nan")


def param_id_text(param_id: object) -> str:
    """A ``param_id`` field as text: up to 16 characters, NUL-terminated or not."""
    if isinstance(param_id, (bytes, bytearray)):
        param_id = param_id.decode("ascii", errors="replace")
    return str(param_id).split("\x00", 1)[0][:16]
