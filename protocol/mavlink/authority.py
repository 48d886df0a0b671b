"""Who may command the vehicle: signed peers, or the allowed ground stations, and nobody else.

* With a signing key, a message carries authority only if its signature
  was good (:mod:`~protocol.mavlink.signing`).
* Without a key, an optional allow-list: ``--gcs ADDR[:PORT]`` (the
  address a UDP or TCP ground station sends from) and ``--gcs-sysid N``
  (its MAVLink system id); with both, both must match. A serial device is
  a wire to one ground station, allowed by an address list.
* With neither, every ground station has authority (the default, for a
  simulator on loopback).

Everyone still gets telemetry and the read-only services (parameter and
mission downloads, PING, TIMESYNC). A message in :data:`WRITES` without
authority is refused the way its protocol refuses: a COMMAND_ACK DENIED,
a PARAM_ERROR PERMISSION_DENIED, a MISSION_ACK DENIED -- like a GCS lock.
Force-disarm in flight is a command like any other: it needs authority,
and the magic value.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .signing import Signing

__all__ = ["Authority", "GcsAddress", "parse_gcs_address", "WRITES"]

WRITES = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM",
                    "MISSION_ITEM_INT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "SETUP_SIGNING",
                    "MISSION_WRITE_PARTIAL_LIST"})
"""Messages that change the vehicle: refused without authority."""


@dataclass(frozen=True)
class GcsAddress:
    """An allowed ground station's address; ``port`` None: any port of that host."""

    host: str
    port: int | None = None

    def matches(self, host: str, port: int) -> bool:
        return host == self.host and (self.port is None or port == self.port)


def parse_gcs_address(text: str) -> GcsAddress:
    """``ADDR`` or ``ADDR:PORT`` (ValueError naming the problem)."""
    host, sep, port_text = text.strip().rpartition(":")
    if not sep:
        host, port_text = text.strip(), ""
    if not host:
        raise ValueError(f"ground station {text!r}: expected ADDR or ADDR:PORT")
    if port_text and not (port_text.isdigit() and 1 <= int(port_text) <= 65535):
        raise ValueError(f"ground station {text!r}: port {port_text!r} is not 1..65535")
    return GcsAddress(host, int(port_text) if port_text else None)


@dataclass
class Authority:
    """The policy of one vehicle (see the module docstring)."""

    signing: Signing = field(default_factory=Signing)
    addresses: tuple[GcsAddress, ...] = ()
    system_ids: frozenset[int] = frozenset()

    @property
    def open(self) -> bool:
        """Whether every ground station has authority."""
        return not (self.signing.enabled or self.addresses or self.system_ids)

    def allows(self, peer, msg) -> bool:
        """Whether ``msg`` from ``peer`` may change the vehicle."""
        if self.signing.enabled and not getattr(msg, "_signed", False):
            return False
        if self.system_ids and msg.get_srcSystem() not in self.system_ids:
            return False
        if self.addresses:
            where = getattr(peer, "host_port", None)
            if where is None:
                return getattr(peer, "kind", None) == "serial"
            return any(a.matches(*where) for a in self.addresses)
        return True

    def why_not(self) -> str:
        """The reason told to a peer refused by :meth:`allows`."""
        if self.signing.enabled:
            return "Refused: unsigned or badly signed (signing is on)"
        return "Refused: not an allowed ground station (telemetry only)"

    def trusted(self, peer) -> bool:
        """Whether SETUP_SIGNING is accepted from ``peer`` (its endpoint is marked trusted)."""
        return getattr(peer, "endpoint", None) in self.signing.trusted
