"""What a ground station set survives a restart: parameters set over MAVLink, the stored mission
and a signing key set by SETUP_SIGNING.

As ArduPilot SITL keeps both in its ``eeprom.bin``, ``sitl --state FILE``
(or ``[sim] state``) keeps them in one JSON file (mode 0600: it may hold the
signing key, as ArduPilot's storage does), written on every change
atomically -- a temporary file beside it, written, fsync'ed, renamed over
the old one, the directory fsync'ed -- so a crash at any moment leaves the
old state or the new one, never a mixture. It is read at start; ``--wipe``
starts clean. A file that is not one of these (another format, another
flavour or system id, a failed checksum, a value out of its range, an item
the vehicle cannot fly) is refused with one line, and nothing of it is
loaded.

File layout: ``{"format": FORMAT, "version": 2, "flavour", "system_id",
"params": {name: value in wire units}, "mission": [[item fields]...],
"signing": null | {"key": 64 hex digits, or "" for signing turned off,
"initial_timestamp": int}, "sha256": hex digest of the rest}``. Floats are
JSON numbers; NaN and infinities (mission items use NaN) as Python's
``json`` writes them. A version 1 file (no ``signing``) still loads.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import astuple, dataclass
from pathlib import Path

from .mission import MissionItem

__all__ = ["StoredState", "StateFile", "StateError", "FORMAT"]

FORMAT = "hero-sitl-mavlink-state"
VERSION = 2
READABLE_VERSIONS = (1, 2)


class StateError(ValueError):
    """A state file that is refused (the message names the file and why, in one line)."""


@dataclass(frozen=True)
class StoredState:
    """The persistent part of one vehicle's MAVLink state."""

    flavour: str
    system_id: int
    params: tuple[tuple[str, float], ...] = ()
    """Parameters set over MAVLink, in the order last set (wire units)."""
    mission: tuple[MissionItem, ...] = ()
    signing_key: bytes | None = None
    """The key SETUP_SIGNING last set (b"": signing turned off by it); None if it never came."""
    signing_timestamp: int = 0
    """The initial timestamp that came with it (10 us since 2015)."""

    def body(self) -> dict:
        signing = None if self.signing_key is None else {"key": self.signing_key.hex(),
                                                         "initial_timestamp": self.signing_timestamp}
        return {"format": FORMAT, "version": VERSION, "flavour": self.flavour, "system_id": self.system_id,
                "params": dict(self.params), "mission": [list(astuple(item)) for item in self.mission],
                "signing": signing}


def _digest(body: dict) -> str:
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=True).encode()).hexdigest()


def encode_state(state: StoredState) -> bytes:
    body = state.body()
    body["sha256"] = _digest(body)
    return json.dumps(body, sort_keys=True, allow_nan=True).encode()


def decode_state(data: bytes, where: str) -> StoredState:
    """The state in ``data`` (StateError if it is not a complete, intact state file)."""
    try:
        body = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StateError(f"state file {where} is corrupt ({exc.__class__.__name__}); fix it, or start with --wipe")
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        raise StateError(f"state file {where} is not a hero-sitl MAVLink state file; use another path or --wipe")
    digest = body.pop("sha256", None)
    if body.get("version") not in READABLE_VERSIONS or digest != _digest(body):
        raise StateError(f"state file {where} is corrupt (version or checksum); fix it, or start with --wipe")
    try:
        params = tuple((str(k), float(v)) for k, v in body["params"].items())
        mission = tuple(MissionItem(*(int(f) if i in (0, 1, 2, 3, 4, 9, 10, 12) else float(f)
                                      for i, f in enumerate(fields)))
                        for fields in body["mission"])
        signing = body.get("signing")
        key, timestamp = None, 0
        if signing is not None:
            key = bytes.fromhex(signing["key"])
            timestamp = int(signing["initial_timestamp"])
            if len(key) not in (0, 32) or timestamp < 0:
                raise ValueError("a signing key is 32 bytes and its timestamp >= 0")
        return StoredState(str(body["flavour"]), int(body["system_id"]), params, mission, key, timestamp)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise StateError(f"state file {where} is corrupt ({exc}); fix it, or start with --wipe") from None


class StateFile:
    """One state file on disk: :meth:`load` at start, :meth:`save` atomically on every change."""

    def __init__(self, path: str) -> None:
        self.path = Path(path)
        self.saves = 0

    def wipe(self) -> None:
        """Start clean: the file is removed (a missing one is fine)."""
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise StateError(f"state file {self.path}: cannot remove it ({exc.strerror})") from None

    def load(self) -> StoredState | None:
        """The stored state, None if there is no file yet (StateError if it is refused)."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise StateError(f"state file {self.path}: {exc.strerror}") from None
        return decode_state(data, str(self.path))

    def check_writable(self) -> None:
        """StateError unless :meth:`save` can write here (its folder exists and takes a new file):
        asked at start, so a state that could never be kept is refused, not lost at the first change."""
        tmp = self._tmp()
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600))
            os.unlink(tmp)
        except OSError as exc:
            raise StateError(f"state file {self.path}: cannot be written there ({exc.strerror or exc})") from None

    def _tmp(self) -> Path:
        directory = self.path.parent if str(self.path.parent) else Path(".")
        return directory / f".{self.path.name}.{os.getpid()}.tmp"

    def save(self, state: StoredState) -> None:
        """Replace the file by ``state``: all of it or nothing, whenever the process dies."""
        data = encode_state(state)
        tmp = self._tmp()
        directory = tmp.parent
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)
        dir_fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
        self.saves += 1
