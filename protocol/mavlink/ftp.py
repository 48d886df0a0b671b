"""MAVLink FTP, as much as the vehicle has of it: no files, every request answered with a NAK.

Ground stations (QGroundControl, MAVSDK) ask for component metadata and
parameter files over FTP first and fall back to the normal protocols on a
NAK; silence would make them wait for their timeouts. File operations are
refused with FILE_NOT_FOUND, anything else with UNKNOWN_COMMAND.
"""

from __future__ import annotations

from .dialect import mavlink as mav

__all__ = ["nak"]

_NAK = 129
_ERR_UNKNOWN_COMMAND = 7
_ERR_FILE_NOT_FOUND = 10
_FILE_OPS = frozenset({3, 4, 6, 7, 8, 10, 11, 12, 13, 14, 15})  # list, open, create, write, remove, ..., burst read
_PAYLOAD = 251


def nak(msg):
    """The FILE_TRANSFER_PROTOCOL NAK answering ``msg``, or None if its payload is too short to answer."""
    payload = bytes(msg.payload)
    if len(payload) < 12:
        return None
    seq = payload[0] | payload[1] << 8
    session, opcode = payload[2], payload[3]
    error = _ERR_FILE_NOT_FOUND if opcode in _FILE_OPS else _ERR_UNKNOWN_COMMAND
    reply = bytearray(_PAYLOAD)
    reply[0], reply[1] = (seq + 1) & 0xFF, ((seq + 1) >> 8) & 0xFF
    reply[2], reply[3], reply[4], reply[5] = session, _NAK, 1, opcode
    reply[12] = error
    return mav.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply))
