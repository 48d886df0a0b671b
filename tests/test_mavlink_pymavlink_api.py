"""pymavlink's private parts the transport relies on, checked loudly so an upgrade that changes them
fails here, with the name of what changed, and not as a silent mis-parse in flight; and the start-up
path that must not load pymavlink at all."""

from __future__ import annotations

import subprocess
import sys

from protocol.mavlink.codec import Decoder, Encoder
from protocol.mavlink.dialect import ProtocolVersion
from protocol.mavlink.dialect import mavlink as mav

PARSER_STATE = ("buf", "buf_index", "expected_length", "have_prefix_error", "robust_parsing", "seq")
"""MAVLink parser attributes :class:`~protocol.mavlink.codec.Decoder` resets between datagrams."""
MESSAGE_INTERNALS = ("_pack", "_fieldnames", "_instance_field", "_instance_offset")
"""MAVLink_message internals :class:`~protocol.mavlink.dialect.ProtocolVersion` defines or calls."""


def test_the_parser_state_the_decoder_resets_exists():
    parser = mav.MAVLink(None)
    missing = [name for name in PARSER_STATE if not hasattr(parser, name)]
    assert missing == [], f"pymavlink's MAVLink parser no longer has {missing}: fix protocol/mavlink/codec.py"
    assert isinstance(parser.buf, bytearray) and isinstance(parser.buf_index, int)
    assert parser.expected_length == mav.HEADER_LEN_V1 + 2, "the parser's initial expected length changed"


def test_the_message_internals_protocol_version_uses_exist():
    msg = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    missing = [name for name in MESSAGE_INTERNALS if not hasattr(msg, name)]
    assert missing == [], f"pymavlink's MAVLink_message no longer has {missing}: fix protocol/mavlink/dialect.py"
    frame = Encoder(1).encode(ProtocolVersion())
    (decoded,) = [m for m in Decoder().datagram(frame)] or [None]
    # common has no PROTOCOL_VERSION: it decodes as an unknown id, but the frame itself must be well formed
    assert decoded is None and frame[0] == 0xFD and frame[7:10] == bytes([44, 1, 0])


def test_a_reset_decoder_parses_the_next_datagram_on_its_own():
    frame = Encoder(1).encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    decoder = Decoder()
    assert decoder.datagram(frame[:7]) == []  # truncated: dropped with its datagram
    assert [m.get_type() for m in decoder.datagram(frame)] == ["HEARTBEAT"]


def test_starting_sitl_without_mavlink_never_imports_pymavlink():
    code = ("import sys; import sitl.runtime.cli as cli; cli.build_parser().parse_args([]);"
            "print('pymavlink' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
