"""MAVLink 2 message signing (the spec's SHA-256 scheme, on pymavlink's signing support), sans IO.

With a key (``--signing-key FILE`` or ``[mavlink] signing_key``, read by
:func:`protocol.mavlink.transport.load_key`) every frame
the vehicle sends is signed, and a frame that arrives unsigned or badly
signed carries no authority (:mod:`~protocol.mavlink.authority`). The key
file holds either 64 hexadecimal digits (the 32-byte key itself) or a
passphrase on its first line, turned into the key by SHA-256 as MAVProxy's
``signing key PASSPHRASE`` and ArduPilot's tools do.

The spec's rules, as checked here: the signature is verified *before* any
timestamp is remembered (pymavlink's own check remembers first, so one
forged frame with a future timestamp could lock a ground station out);
per stream (link id, system, component) timestamps must increase; a new
stream may be at most one minute behind the vehicle's clock. Timestamps
are 10 microsecond units since 2015-01-01 (wall clock, passed in). A key
can be changed with SETUP_SIGNING only over an endpoint marked trusted;
an all-zero key there turns signing off.
"""

from __future__ import annotations

import hashlib
import hmac
import re

from .dialect import mavlink

__all__ = ["Signing", "SigningParser", "key_from_text", "signing_timestamp", "EPOCH_2015", "KeyFileError"]

EPOCH_2015 = 1420070400
"""2015-01-01T00:00:00Z, the origin of signing timestamps (Unix seconds)."""
NEW_STREAM_SLACK = 6_000_000
"""A new stream's first timestamp may be this far behind the vehicle's (one minute, in 10 us units)."""


class KeyFileError(ValueError):
    """A signing key file that cannot be used (the message names the file and why)."""


def signing_timestamp(epoch_s: float) -> int:
    """The signing timestamp of wall-clock time ``epoch_s`` (Unix seconds)."""
    return max(0, int((epoch_s - EPOCH_2015) * 1e5))


def key_from_text(text: str, where: str) -> bytes:
    """The 32-byte key a key file's ``text`` holds: 64 hex digits, or a passphrase (SHA-256 of its first line)."""
    text = text.strip()
    if not text:
        raise KeyFileError(f"signing key file {where} is empty: write a passphrase or 64 hex digits in it")
    if re.fullmatch(r"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text)
    return hashlib.sha256(text.splitlines()[0].encode("utf-8")).digest()


class Signing:
    """The vehicle's signing state, shared by its decoders, encoders and link.

    ``key`` None: signing off. ``trusted``: indices of the endpoints over
    which SETUP_SIGNING is accepted. Replacing the key is one reference
    assignment (read by the IO and simulation threads).
    """

    def __init__(self, key: bytes | None = None, trusted: frozenset[int] = frozenset()) -> None:
        self.key = key
        self.trusted = trusted
        self.initial_timestamp = 0

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def set_key(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """SETUP_SIGNING: a new key (None or all zeros: off) and the timestamp to start from."""
        self.key = key if key and any(key) else None
        self.initial_timestamp = max(self.initial_timestamp, int(initial_timestamp))


class SigningParser(mavlink.MAVLink):
    """pymavlink's parser with the spec's order: signature first, then the timestamp rules."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        signing = self.signing
        digest = hashlib.sha256(signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            return False
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # a replay, or a frame out of order
        elif timestamp + NEW_STREAM_SLACK < signing.timestamp:
            return False  # a new stream starting more than a minute in the past
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True
