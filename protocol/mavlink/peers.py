"""The ground stations a vehicle talks to: who they are, when they were last heard, their telemetry.

A peer is anything hashable the transport names a ground station by (an
address on an endpoint, a TCP connection, a serial device). *Configured*
peers (the target of a ``udp:`` endpoint, a ``tcp:`` server, a serial
device, an accepted TCP connection) are told from the start and never
expire; a peer *heard* from (a sender of valid MAVLink) is dropped after
:data:`PEER_TIMEOUT_S` of silence. When the table is full a new peer
evicts the longest-silent heard peer -- but never one heard in the last
:data:`PROTECTED_S` nor one with a transfer in progress: if every peer is
protected, the newcomer is not admitted (its messages are ignored), so
spoofed heartbeats cannot push a live ground station out.

Telemetry streams go to configured peers, and to heard peers while they
send HEARTBEATs: a peer silent for :data:`STREAM_GRACE_S` (no heartbeat
since then, nor since it was first heard) gets answers to its requests but
no streams. Time is wall time in seconds, passed in.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from .streams import StreamScheduler

__all__ = ["PeerState", "PeerTable", "PEER_TIMEOUT_S", "MAX_PEERS", "PROTECTED_S", "STREAM_GRACE_S"]

log = logging.getLogger("sitl.mavlink")

PEER_TIMEOUT_S = 60.0
"""A ground station heard from (not configured) is dropped after this long without valid MAVLink."""
MAX_PEERS = 32
"""The most peers at once; a new one evicts the longest-silent unprotected ground station that was not configured."""
PROTECTED_S = 5.0
"""A peer heard this recently is never evicted."""
STREAM_GRACE_S = 5.0
"""Streams of a heard peer stop this long after its last HEARTBEAT (or its first message, if none)."""


@dataclass
class PeerState:
    """One ground station: its telemetry schedule and when it was last heard."""

    peer: object
    announced: bool
    """Configured (told from the start, never expires) rather than heard."""
    streams: StreamScheduler
    last_heard: float
    heard: bool = False
    last_heartbeat: float | None = None
    mavlink1: bool = False
    """Its last message came as MAVLink 1: it is answered in MAVLink 1."""
    first_heard: float = 0.0

    def streaming(self, now: float) -> bool:
        """Whether streams go to it now (configured, or a HEARTBEAT within STREAM_GRACE_S)."""
        if self.announced:
            return True
        since = self.last_heartbeat if self.last_heartbeat is not None else self.first_heard
        return now - since <= STREAM_GRACE_S


class PeerTable:
    """The peers of one vehicle; ``on_remove(peer)`` is called for each one dropped."""

    def __init__(self, on_remove: Callable[[object], None], busy: Callable[[object], bool] = lambda peer: False) -> None:
        self._peers: dict[object, PeerState] = {}
        self._on_remove = on_remove
        self._busy = busy
        self.refused = 0
        """Newcomers not admitted because every peer was protected."""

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

    def add(self, peer: object, now: float, announced: bool = False) -> PeerState | None:
        """The state of ``peer``, created (evicting if full) if it is new; None if it cannot be admitted."""
        state = self._peers.get(peer)
        if state is None:
            if len(self._peers) >= MAX_PEERS and not announced:
                evictable = [p for p in self._peers.values()
                             if not p.announced and now - p.last_heard > PROTECTED_S and not self._busy(p.peer)]
                if not evictable:
                    if not self.refused:
                        log.warning("MAVLink peer %s not admitted: %d ground stations, all recently heard "
                                    "(logged once)", peer, len(self._peers))
                    self.refused += 1
                    return None
                self.remove(min(evictable, key=lambda p: p.last_heard).peer)
            state = self._peers[peer] = PeerState(peer, announced, StreamScheduler(now), now, first_heard=now)
            log.info("MAVLink peer %s %s", peer, "configured" if announced else "heard")
        return state

    def heard(self, peer: object, now: float, heartbeat: bool = False, mavlink1: bool = False) -> PeerState | None:
        """``peer`` sent valid MAVLink at ``now`` (None if it is not admitted)."""
        state = self.add(peer, now)
        if state is not None:
            state.last_heard = now
            state.heard = True
            state.mavlink1 = mavlink1
            if heartbeat:
                state.last_heartbeat = now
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
