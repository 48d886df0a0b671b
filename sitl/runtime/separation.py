"""Separation between the vehicles of a fleet: near misses and collisions, edge-triggered.

Distances are between rotor hubs (the airframes' positions) in one common
frame, metres. A pair is reported once when it comes closer than the
near-miss distance, and again only after it has opened beyond
:data:`REARM_FACTOR` times that distance (so two vehicles hovering at the
threshold do not flood the log); a collision is reported once per pair --
after it both vehicles are crashed.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

__all__ = ["SeparationMonitor", "Encounter", "EncounterKind", "REARM_FACTOR"]

REARM_FACTOR = 1.2
"""A pair that had a near miss is watched again once it is this many near-miss distances apart."""


class EncounterKind(enum.Enum):
    NEAR_MISS = "near miss"
    COLLISION = "collision"


@dataclass(frozen=True)
class Encounter:
    """Vehicles ``a`` < ``b`` (fleet indexes) met: hub distance m and closing speed m/s (> 0: closing)."""

    kind: EncounterKind
    a: int
    b: int
    distance_m: float
    closing_speed_m_s: float


_CLEAR, _NEAR, _COLLIDED = 0, 1, 2


class SeparationMonitor:
    """Watches every pair of ``count`` vehicles; :meth:`update` returns the new encounters."""

    def __init__(self, count: int, near_miss_m: float, collision_m: float) -> None:
        if not 0 < collision_m <= near_miss_m:
            raise ValueError(f"need 0 < collision_m <= near_miss_m, got {collision_m!r}, {near_miss_m!r}")
        self.count = count
        self.near_miss_m = near_miss_m
        self.collision_m = collision_m
        self._state = np.zeros((count, count), dtype=np.int8)
        self._upper = np.triu(np.ones((count, count), dtype=bool), k=1)
        self._self = np.diag(np.full(count, np.inf))  # added to the squared distances: no vehicle is its own nearest
        self._near_pairs = 0  # pairs in the near-miss state (waiting to open beyond the re-arm distance)
        self.min_separation_m = np.full(count, np.inf)
        """Each vehicle's smallest distance to any other so far, m (inf for a fleet of one)."""
        self.current_min_m = np.inf
        """The smallest distance between any two vehicles at the last update, m."""

    def _squared(self, position_m: np.ndarray) -> np.ndarray:
        """Squared hub distances, m^2 (count x count; inf on the diagonal)."""
        d = position_m[:, None, :] - position_m[None, :, :]
        return np.einsum("ijk,ijk->ij", d, d) + self._self

    def observe(self, position_m: np.ndarray) -> None:
        """Take the smallest distance of a starting position (no encounters: those come from :meth:`update`)."""
        if self.count >= 2:
            self.current_min_m = float(np.sqrt(self._squared(position_m).min()))

    def update(self, position_m: np.ndarray, velocity_m_s: np.ndarray) -> list[Encounter]:
        """Positions and velocities (count x 3, common frame) after a step -> new encounters.

        While every pair is beyond the re-arm distance (the usual case) nothing can be reported
        and only the nearest distances are taken (sqrt of the smallest square: the same values).
        """
        if self.count < 2:
            return []
        dist2 = self._squared(position_m)
        nearest = np.sqrt(dist2.min(axis=1))
        np.minimum(self.min_separation_m, nearest, out=self.min_separation_m)
        self.current_min_m = float(nearest.min())
        state = self._state
        if self.current_min_m > REARM_FACTOR * self.near_miss_m:
            if self._near_pairs:
                state[state == _NEAR] = _CLEAR
                self._near_pairs = 0
            return []
        dist = np.sqrt(dist2)
        collide = self._upper & (dist < self.collision_m) & (state != _COLLIDED)
        near = self._upper & (dist < self.near_miss_m) & (state == _CLEAR) & ~collide
        rearm = self._upper & (state == _NEAR) & (dist > REARM_FACTOR * self.near_miss_m)
        state[rearm] = _CLEAR
        out = []
        for kind, mask, new_state in ((EncounterKind.COLLISION, collide, _COLLIDED),
                                      (EncounterKind.NEAR_MISS, near, _NEAR)):
            for a, b in zip(*np.nonzero(mask)):
                dv = velocity_m_s[b] - velocity_m_s[a]
                r = position_m[b] - position_m[a]
                closing = -float(np.dot(dv, r)) / max(float(dist[a, b]), 1e-9) + 0.0  # no "-0.00"
                out.append(Encounter(kind, int(a), int(b), float(dist[a, b]), closing))
            state[mask] = new_state
        self._near_pairs = int(np.count_nonzero(state == _NEAR))
        return out
