"""MAVLink endpoints as the user writes them: ``udp:HOST:PORT``, ``udpin:``, ``tcpin:``, ``tcp:``, serial.

=========================  =====================================================
``udp:HOST:PORT``          send to a ground station listening there (as SITLs
(``udpout:HOST:PORT``)     do); replies come back to the same socket
``udp:PORT``               short for ``udp:127.0.0.1:PORT``
``udpin:HOST:PORT``        listen; talk to every sender of valid MAVLink
``tcpin:HOST:PORT``        serve TCP; every accepted connection is a peer
``tcp:HOST:PORT``          connect to a TCP server (``tcpout:`` too)
``/dev/ttyUSB0[:BAUD]``    a serial device (``serial:`` prefix optional)
=========================  =====================================================

A missing host means 127.0.0.1 (loopback); a listening endpoint may use
port 0 to let the system choose one (it is logged). With no endpoint at all
the transport uses :data:`DEFAULT_ENDPOINT`. Parsing is pure: names are
resolved only when the transport opens the endpoint. A malformed endpoint
raises :class:`~sitl.runtime.participant.UserError` naming it and the accepted forms.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from sitl.runtime.participant import UserError

__all__ = ["Endpoint", "parse_endpoint", "parse_endpoints", "DEFAULT_ENDPOINT", "DEFAULT_SERIAL_BAUD",
           "FORMS"]

DEFAULT_ENDPOINT = "udp:127.0.0.1:14550"
"""Where the vehicle talks when no endpoint is given: a ground station on this machine."""
DEFAULT_SERIAL_BAUD = 57600
"""Baud rate of a serial endpoint written without one (the telemetry-radio default)."""
DEFAULT_HOST = "127.0.0.1"

FORMS = "udp:HOST:PORT, udp:PORT, udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT, /dev/DEVICE[:BAUD]"

_KINDS = {"udp": "udpout", "udpout": "udpout", "udpin": "udpin", "tcpin": "tcpin", "tcp": "tcpout",
          "tcpout": "tcpout"}
_LISTENING = {"udpin", "tcpin"}
_HOST_RE = re.compile(r"^(?:\d{1,3}(?:\.\d{1,3}){3}|[A-Za-z0-9](?:[A-Za-z0-9.-]{0,252}[A-Za-z0-9])?)$")


@dataclass(frozen=True)
class Endpoint:
    """One place the vehicle talks MAVLink: ``kind`` is udpout, udpin, tcpin, tcpout or serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def listening(self) -> bool:
        """Whether the vehicle waits for peers to come (udpin, tcpin)."""
        return self.kind in _LISTENING

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def _bad(text: str, why: str) -> UserError:
    return UserError(f"endpoint {text!r}: {why}; use one of {FORMS}")


def _port(text: str, value: str, kind: str) -> int:
    if not value.isdigit():
        raise _bad(text, f"port {value!r} is not a number")
    port = int(value)
    low = 0 if kind in _LISTENING else 1
    if not low <= port <= 65535:
        raise _bad(text, f"port {port} outside {low}..65535")
    return port


def parse_endpoint(text: str) -> Endpoint:
    """The :class:`Endpoint` that ``text`` describes (raises UserError if malformed)."""
    if not isinstance(text, str) or not text.strip():
        raise _bad(str(text), "empty")
    text = text.strip()
    scheme, sep, rest = text.partition(":")
    if scheme == "serial":
        return _serial(text, rest)
    if text.startswith("/") or re.match(r"^COM\d+(:\d+)?$", text, re.IGNORECASE):
        return _serial(text, text)
    if not sep or scheme not in _KINDS:
        raise _bad(text, f"unknown kind {scheme!r}")
    kind = _KINDS[scheme]
    parts = rest.split(":")
    if len(parts) == 1:
        host, port_text = DEFAULT_HOST, parts[0]
    elif len(parts) == 2:
        host, port_text = parts[0] or DEFAULT_HOST, parts[1]
    else:
        raise _bad(text, "expected HOST:PORT")
    if not _HOST_RE.match(host):
        raise _bad(text, f"host {host!r} is not an address or a host name")
    return Endpoint(kind, host=host, port=_port(text, port_text, kind))


def _serial(text: str, spec: str) -> Endpoint:
    device, sep, baud_text = spec.rpartition(":")
    if not sep or not baud_text.isdigit():
        device, baud_text = spec, ""
    if not device:
        raise _bad(text, "no serial device")
    baud = int(baud_text) if baud_text else DEFAULT_SERIAL_BAUD
    if not 50 <= baud <= 4_000_000:
        raise _bad(text, f"baud {baud} outside 50..4000000")
    return Endpoint("serial", device=device, baud=baud)


def parse_endpoints(texts) -> list[Endpoint]:
    """Every endpoint of ``texts`` (the default one if empty); duplicates are an error."""
    endpoints = [parse_endpoint(t) for t in (texts or [DEFAULT_ENDPOINT])]
    seen = set()
    for endpoint in endpoints:
        if str(endpoint) in seen and not (endpoint.listening and endpoint.port == 0):
            raise UserError(f"endpoint {endpoint} given twice")
        seen.add(str(endpoint))
    return endpoints
