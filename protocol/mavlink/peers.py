"""The ground stations a vehicle talks to: who they are, when they were last heard, their telemetry.

A peer is anything hashable the transport names a ground station by (an
address on an endpoint, a TCP connection, a serial device). *Configured*
peers (the target of a ``udp:`` endpoint, a ``tcp:`` server, a serial
device, an accepted TCP connection) are told from the start and never
expire; a peer *heard* from (a sender of valid MAVLink) is dropped after
:data:`PEER_TIMEOUT_S` of silence, and when the table is full a new one
evicts the longest-silent heard peer. Time is wall time in seconds, passed in.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from .streams import StreamScheduler

__all__ = ["PeerState", "PeerTable", "PEER_TIMEOUT_S", "MAX_PEERS"]

log = logging.getLogger("sitl.mavlink")

PEER_TIMEOUT_S = 60.0
"""A ground station heard from (not configured) is dropped after this long without valid MAVLink."""
MAX_PEERS = 32
"""The most peers at once; a new one evicts the longest-silent ground station that was not configured."""


@dataclass
class PeerState:
    """One ground station: its telemetry schedule and when it was last heard."""

    peer: object
    announced: bool
    """Configured (told from the start, never expires) rather than heard."""
    streams: StreamScheduler
    last_heard: float
    heard: bool = False


class PeerTable:
    """The peers of one vehicle; ``on_remove(peer)`` is called for each one dropped."""

    def __init__(self, on_remove: Callable[[object], None]) -> None:
        self._peers: dict[object, PeerState] = {}
        self._on_remove = on_remove

    def __len__(self) -> int:
        return len(self._peers)

    def __contains__(self, peer: object) -> bool:
        return peer in self._peers

    def __iter__(self) -> Iterator[object]:
        return iter(self._peers)

    def get(self, peer: object) -> PeerState | None:
        return self._peers.get(peer)

    def states(self) -> list[PeerState]:
        return list(self._peers.values())

    def add(self, peer: object, now: float, announced: bool = False) -> PeerState:
        """The state of ``peer``, created (evicting if full) if it is new."""
        state = self._peers.get(peer)
        if state is None:
            if len(self._peers) >= MAX_PEERS:
                silent = [p for p in self._peers.values() if not p.announced]
                if silent:
                    self.remove(min(silent, key=lambda p: p.last_heard).peer)
            state = self._peers[peer] = PeerState(peer, announced, StreamScheduler(now), now)
            log.info("MAVLink peer %s %s", peer, "configured" if announced else "heard")
        return state

    def heard(self, peer: object, now: float) -> PeerState:
        """``peer`` sent valid MAVLink at ``now``."""
        state = self.add(peer, now)
        state.last_heard = now
        state.heard = True
        return state

    def remove(self, peer: object) -> None:
        if self._peers.pop(peer, None) is not None:
            self._on_remove(peer)
            log.info("MAVLink peer %s gone", peer)

    def expire(self, now: float) -> None:
        """Drop the heard peers silent for longer than PEER_TIMEOUT_S."""
        for state in list(self._peers.values()):
            if not state.announced and now - state.last_heard > PEER_TIMEOUT_S:
                self.remove(state.peer)
