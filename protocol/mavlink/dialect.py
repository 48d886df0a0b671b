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
import struct

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

__all__ = ["mavlink", "MAV_COMP_ID_AUTOPILOT1", "param_id_text", "NAN", "ProtocolVersion",
           "MAVLINK_MSG_ID_PROTOCOL_VERSION"]

MAV_COMP_ID_AUTOPILOT1 = mavlink.MAV_COMP_ID_AUTOPILOT1
NAN = float("nan")

MAVLINK_MSG_ID_PROTOCOL_VERSION = 300


class ProtocolVersion(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (id 300): the MAVLink 2 handshake QGroundControl asks for.

    Part of MAVLink's ``standard`` set but missing from pymavlink 2.4's
    ``common``; only sent, so only packing is defined. Wire order: the three
    uint16 versions, then the two 8-byte hashes (CRC extra 217).
    """

    id = MAVLINK_MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    crc_extra = 217
    _struct = struct.Struct("<HHH8B8B")

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = [0] * 8
        self.library_version_hash = [0] * 8

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        payload = self._struct.pack(self.version, self.min_version, self.max_version, *self.spec_version_hash,
                                    *self.library_version_hash)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def param_id_text(param_id: object) -> str:
    """A ``param_id`` field as text: up to 16 characters, NUL-terminated or not."""
    if isinstance(param_id, (bytes, bytearray)):
        param_id = param_id.decode("ascii", errors="replace")
    return str(param_id).split("\x00", 1)[0][:16]
