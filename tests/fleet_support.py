"""Helpers of the fleet tests: the shared subprocess helper with the fleet's wait bound, free port blocks."""

from __future__ import annotations

import functools
import socket
import sys

import conftest

T = 20.0
"""Wall seconds: the bound of a fleet test's waits (several vehicles start)."""
SITL = [sys.executable, "-m", "sitl"]

Process = functools.partial(conftest.Process, wait_s=T)
"""A :class:`conftest.Process` whose waits are bounded by :data:`T`."""


def free_udp_ports(count: int, start: int = 24540, attempts: int = 200) -> int:
    """A base port such that ``count`` consecutive UDP and TCP ports from it are free on 127.0.0.1."""
    for base in range(start, start + attempts * count, count):
        socks = []
        try:
            for port in range(base, base + count):
                for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    s = socket.socket(socket.AF_INET, kind)
                    socks.append(s)
                    s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {count} consecutive free ports from {start}")
