"""The MAVLink mission microservice, sans IO: upload, download, clear, on wall-time timeouts.

Messages in (with the peer they came from and the wall time), messages out
(each addressed to a peer, or ``None`` for every ground station).
Upload follows the protocol's recommendation: the vehicle asks for each
item with MISSION_REQUEST_INT (a legacy MISSION_ITEM answer is accepted as
well), asks again after :attr:`MissionService.item_timeout_s` without an
answer, and after :attr:`MissionService.retries` unanswered requests gives
up with MISSION_ACK OPERATION_CANCELLED. Items out of order are dropped and
the expected one asked for again. Each item is checked when it arrives; the
first one the vehicle cannot fly ends the upload with the matching
MISSION_ACK error and a STATUSTEXT naming the item. The stored mission is
replaced only when the last item has arrived and been accepted: a failed,
cancelled or abandoned upload leaves the old mission (and its flight)
untouched. If the final MISSION_ACK is lost and the ground station sends
the last item again, the ACK is repeated.

Downloads are answered from a snapshot taken at MISSION_REQUEST_LIST, so an
upload by another ground station completing meanwhile cannot mix two
missions. Geofence and rally points are not supported: their download is
empty, their upload refused with MAV_MISSION_UNSUPPORTED, their clear accepted.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from .dialect import mavlink as mav

__all__ = ["MissionItem", "MissionService", "Upload", "MISSION", "GLOBAL_FRAMES", "INT_FRAME_OF"]

log = logging.getLogger("sitl.mavlink")

MISSION = mav.MAV_MISSION_TYPE_MISSION

INT_FRAME_OF = {
    mav.MAV_FRAME_GLOBAL: mav.MAV_FRAME_GLOBAL_INT,
    mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
"""Float global frames (MISSION_ITEM) and their integer variants, as items are stored."""
GLOBAL_FRAMES = frozenset(INT_FRAME_OF) | frozenset(INT_FRAME_OF.values())

MAX_ITEMS = 20000
"""The most items a mission may have (MISSION_COUNT above it: MAV_MISSION_NO_SPACE)."""


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item, as MISSION_ITEM_INT carries it (lat/lon in 1e-7 deg for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_message(cls, msg) -> "MissionItem":
        """From MISSION_ITEM_INT, or from a legacy MISSION_ITEM (float degrees become 1e-7 deg)."""
        frame, x, y = msg.frame, msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            if frame in INT_FRAME_OF:
                frame = INT_FRAME_OF[frame]
                x, y = _e7(x), _e7(y)
            else:
                x, y = _int(x), _int(y)
        return cls(msg.seq, frame, msg.command, msg.current, msg.autocontinue, float(msg.param1),
                   float(msg.param2), float(msg.param3), float(msg.param4), int(x), int(y), float(msg.z),
                   getattr(msg, "mission_type", MISSION))

    def to_message(self, target_system: int, target_component: int, current: bool):
        return mav.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, int(current),
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z,
            self.mission_type)


def _e7(deg: float) -> int:
    try:
        return max(-2**31, min(2**31 - 1, int(round(deg * 1e7))))
    except (ValueError, OverflowError):  # NaN or inf: an invalid position, refused by the check
        return 2**31 - 1


def _int(value: float) -> int:
    try:
        return max(-2**31, min(2**31 - 1, int(round(value))))
    except (ValueError, OverflowError):
        return 0


@dataclass
class Upload:
    """An upload in progress: who sends it, how many items, what has arrived."""

    peer: object
    sysid: int
    compid: int
    count: int
    items: list
    requested_at: float
    retries: int = 0

    @property
    def expected(self) -> int:
        return len(self.items)


CheckItem = Callable[[MissionItem, int], "tuple[int, str] | None"]
"""(item, count) -> None if the vehicle can fly it, else (MAV_MISSION_RESULT, reason)."""


class MissionService:
    """The mission protocol state machine of one vehicle (mission type 0; fence and rally empty).

    ``check_item`` validates each arriving item; ``on_replace(items)`` is
    called with the new mission when an upload completes (``()`` on clear);
    ``current_seq()`` is the item being flown (the ``current`` flag of
    downloads); ``home_item()``, if given, is what an empty mission
    downloads as (ArduPilot's home at seq 0); ``statustext(severity, text)``
    builds what stands for a STATUSTEXT in the output (the link chunks long texts).
    """

    def __init__(self, check_item: CheckItem, on_replace: Callable[[tuple], None],
                 current_seq: Callable[[], int], statustext: Callable[[int, str], object],
                 home_item: Callable[[], MissionItem] | None = None, *,
                 item_timeout_s: float = 0.25, retries: int = 10) -> None:
        self.check_item = check_item
        self.on_replace = on_replace
        self.current_seq = current_seq
        self.statustext = statustext
        self.home_item = home_item
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.items: tuple[MissionItem, ...] = ()
        self.upload: Upload | None = None
        self._last_upload: tuple[object, int, int, int] | None = None  # (peer, sysid, compid, count)
        self._snapshots: dict[object, tuple[MissionItem, ...]] = {}
        self.uploads_completed = 0
        self.uploads_failed = 0

    # -- helpers -------------------------------------------------------------------
    @staticmethod
    def _ack(peer, msg, result: int, mission_type: int = MISSION):
        return peer, mav.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                     mission_type)

    def _request(self, up: Upload):
        return up.peer, mav.MAVLink_mission_request_int_message(up.sysid, up.compid, up.expected, MISSION)

    def download_items(self) -> tuple[MissionItem, ...]:
        """What a download returns now: the stored mission (or the home slot alone if empty)."""
        if not self.items and self.home_item is not None:
            return (self.home_item(),)
        return self.items

    def replace(self, items: tuple[MissionItem, ...]) -> None:
        """Store ``items`` as the mission (also used to clear it)."""
        self.items = tuple(items)
        self.on_replace(self.items)

    # -- messages in -------------------------------------------------------------------
    def handle(self, peer, msg, now: float) -> list:
        """Process one mission-protocol message; returns the messages to send."""
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", MISSION)
        if kind == "MISSION_COUNT":
            return self._count(peer, msg, mission_type, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(peer, msg, mission_type, now)
        if kind == "MISSION_REQUEST_LIST":
            items = self.download_items() if mission_type == MISSION else ()
            self._snapshots[peer] = items
            return [(peer, mav.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                             len(items), mission_type))]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._send_item(peer, msg, mission_type)
        if kind == "MISSION_ACK":
            up = self.upload
            if up is not None and up.peer == peer and msg.type == mav.MAV_MISSION_OPERATION_CANCELLED:
                self._abandon("cancelled by the ground station")
            self._snapshots.pop(peer, None)
            return []
        if kind == "MISSION_CLEAR_ALL":
            if mission_type == MISSION:
                if self.upload is not None and self.upload.peer == peer:
                    self._abandon("replaced by a clear")
                self.replace(())
            return [self._ack(peer, msg, mav.MAV_MISSION_ACCEPTED, mission_type)]
        return []

    def _count(self, peer, msg, mission_type: int, now: float) -> list:
        if mission_type != MISSION:
            return [self._ack(peer, msg, mav.MAV_MISSION_UNSUPPORTED, mission_type)]
        up = self.upload
        if up is not None and up.peer != peer:
            return [self._ack(peer, msg, mav.MAV_MISSION_DENIED),
                    (peer, self.statustext(mav.MAV_SEVERITY_WARNING,
                                           "Mission upload refused: another upload is in progress"))]
        if up is not None:
            self._abandon("restarted by a new MISSION_COUNT")
        count = msg.count
        if count > MAX_ITEMS:
            return [self._ack(peer, msg, mav.MAV_MISSION_NO_SPACE),
                    (peer, self.statustext(mav.MAV_SEVERITY_WARNING,
                                           f"Mission of {count} items refused: at most {MAX_ITEMS}"))]
        if count == 0:
            self.replace(())
            self._last_upload = None
            return [self._ack(peer, msg, mav.MAV_MISSION_ACCEPTED)]
        self.upload = Upload(peer, msg.get_srcSystem(), msg.get_srcComponent(), count, [], now)
        self._last_upload = None
        return [self._request(self.upload)]

    def _item(self, peer, msg, mission_type: int, now: float) -> list:
        up = self.upload
        if up is None or up.peer != peer:
            last = self._last_upload
            if (last is not None and last[0] == peer and msg.seq == last[3] - 1
                    and mission_type == MISSION):
                return [self._ack(peer, msg, mav.MAV_MISSION_ACCEPTED)]  # our final ACK was lost
            return []
        if mission_type != MISSION:
            return []
        if msg.seq != up.expected:
            return [self._request(up)]  # out of order: dropped, the expected one asked for again
        item = MissionItem.from_message(msg)
        problem = self.check_item(item, up.count)
        if problem is not None:
            result, reason = problem
            self.upload = None
            self.uploads_failed += 1
            log.info("mission upload refused at item %d: %s", item.seq, reason)
            return [self._ack(peer, msg, result),
                    (peer, self.statustext(mav.MAV_SEVERITY_ERROR, f"Mission item {item.seq}: {reason}")),
                    (peer, self.statustext(mav.MAV_SEVERITY_ERROR, "Mission rejected; kept the old one"))]
        up.items.append(item)
        up.requested_at = now
        up.retries = 0
        if up.expected < up.count:
            return [self._request(up)]
        self.upload = None
        self._last_upload = (peer, up.sysid, up.compid, up.count)
        self.uploads_completed += 1
        self.replace(tuple(up.items))
        return [self._ack(peer, msg, mav.MAV_MISSION_ACCEPTED)]

    def _send_item(self, peer, msg, mission_type: int) -> list:
        items = self._snapshots.get(peer)
        if items is None or mission_type != MISSION:
            items = self.download_items() if mission_type == MISSION else ()
        if not 0 <= msg.seq < len(items):
            return [self._ack(peer, msg, mav.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        item = items[msg.seq]
        return [(peer, item.to_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                       item.seq == self.current_seq()))]

    def _abandon(self, why: str) -> None:
        if self.upload is not None:
            log.info("mission upload abandoned (%s); the old mission stays", why)
            self.upload = None
            self.uploads_failed += 1

    # -- time ------------------------------------------------------------------------
    def poll(self, now: float) -> list:
        """Ask again for an item that did not arrive; give up after the retries."""
        up = self.upload
        if up is None or now - up.requested_at < self.item_timeout_s:
            return []
        if up.retries >= self.retries:
            self._abandon(f"no item {up.expected} after {up.retries + 1} requests")
            return [(up.peer, mav.MAVLink_mission_ack_message(up.sysid, up.compid,
                                                              mav.MAV_MISSION_OPERATION_CANCELLED, MISSION)),
                    (up.peer, self.statustext(mav.MAV_SEVERITY_WARNING,
                                              "Mission upload timed out; kept the old one"))]
        up.retries += 1
        up.requested_at = now
        return [self._request(up)]

    def busy(self, peer) -> bool:
        """Whether ``peer`` has an upload in progress."""
        return self.upload is not None and self.upload.peer == peer

    def forget_peer(self, peer) -> list:
        """A peer went away: its download snapshot is dropped, its upload cancelled (the MISSION_ACK to send)."""
        self._snapshots.pop(peer, None)
        up = self.upload
        if up is None or up.peer != peer:
            return []
        self._abandon("the ground station went away")
        return [(peer, mav.MAVLink_mission_ack_message(up.sysid, up.compid, mav.MAV_MISSION_OPERATION_CANCELLED,
                                                       MISSION))]
