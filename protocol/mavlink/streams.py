"""The telemetry scheduler of one peer: which message is due when, on wall time.

Every peer gets the default rates (:data:`DEFAULT_RATES_HZ`); a ground
station changes its own with SET_MESSAGE_INTERVAL (interval in
microseconds; -1 stops the message, 0 restores its default), with the legacy
REQUEST_DATA_STREAM (a stream group at a rate; start_stop 0 stops it, a rate
of 0 restores the defaults) or asks for one message with REQUEST_MESSAGE
(handled by the link, not here). Rates are in wall time so a ground station
sees the same message rate at any speed-up; a message is never sent more
than once per call of :meth:`StreamScheduler.due` (at most once per control
step or service), and a scheduler that fell behind does not burst to catch up.
"""

from __future__ import annotations

from .dialect import mavlink as mav

__all__ = ["StreamScheduler", "DEFAULT_RATES_HZ", "STREAMED", "DATA_STREAMS", "HEARTBEAT_INTERVAL_S",
           "MAX_RATE_HZ"]

HEARTBEAT_INTERVAL_S = 1.0
"""HEARTBEAT is not a stream: always 1 Hz of wall time."""

MAX_RATE_HZ = 100.0
"""The fastest rate a ground station may ask for; faster requests are capped."""

DEFAULT_RATES_HZ = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_WIND_COV: 1.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mav.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 2.0,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_ALTITUDE: 4.0,
}
"""Messages streamed by default and their rates (Hz of wall time)."""

STREAMED = frozenset(DEFAULT_RATES_HZ)
"""The messages that can be streamed (SET_MESSAGE_INTERVAL of anything else is UNSUPPORTED)."""

DATA_STREAMS = {
    mav.MAV_DATA_STREAM_RAW_SENSORS: (mav.MAVLINK_MSG_ID_GPS_RAW_INT,),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_GPS_RAW_INT,
                                          mav.MAVLINK_MSG_ID_MISSION_CURRENT, mav.MAVLINK_MSG_ID_SYSTEM_TIME),
    mav.MAV_DATA_STREAM_RC_CHANNELS: (mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,),
    mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                   mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ALTITUDE),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (mav.MAVLINK_MSG_ID_BATTERY_STATUS, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                                 mav.MAVLINK_MSG_ID_HOME_POSITION),
}
"""The legacy REQUEST_DATA_STREAM groups (as ArduPilot groups its streams); ALL (0) is every one."""


class StreamScheduler:
    """Per-peer message intervals and due times (seconds of wall time)."""

    def __init__(self, now: float) -> None:
        self._interval: dict[int, float | None] = {}
        self._next: dict[int, float] = {}
        self.next_heartbeat = now
        # spread the first messages over a tenth of a second instead of one burst
        for i, (msg_id, hz) in enumerate(sorted(DEFAULT_RATES_HZ.items())):
            self._interval[msg_id] = 1.0 / hz
            self._next[msg_id] = now + 0.01 * i
        self._recompute()

    def _recompute(self) -> None:
        times = [t for msg_id, t in self._next.items() if self._interval[msg_id] is not None]
        self.next_due = min(times + [self.next_heartbeat])

    # -- changing rates -------------------------------------------------------------
    def set_interval(self, msg_id: int, interval_us: float, now: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 stops, 0 restores the default, > 0 sets (capped). False if not streamable."""
        if msg_id not in STREAMED:
            return False
        if interval_us < 0:
            self._interval[msg_id] = None
        elif interval_us == 0:
            self._interval[msg_id] = 1.0 / DEFAULT_RATES_HZ[msg_id]
        else:
            self._interval[msg_id] = max(interval_us * 1e-6, 1.0 / MAX_RATE_HZ)
        self._next[msg_id] = now
        self._recompute()
        return True

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's value: the interval in us, -1 if stopped, 0 if not streamable."""
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return int(HEARTBEAT_INTERVAL_S * 1e6)
        if msg_id not in STREAMED:
            return 0
        interval = self._interval[msg_id]
        return -1 if interval is None else int(round(interval * 1e6))

    def request_data_stream(self, stream_id: int, rate_hz: float, start: bool, now: float) -> bool:
        """REQUEST_DATA_STREAM: a group's messages at ``rate_hz`` (0: defaults) or stopped. False if unknown."""
        if stream_id == mav.MAV_DATA_STREAM_ALL:
            ids = STREAMED
        elif stream_id in DATA_STREAMS:
            ids = DATA_STREAMS[stream_id]
        else:
            return False
        for msg_id in ids:
            if not start:
                self.set_interval(msg_id, -1, now)
            elif rate_hz <= 0:
                self.set_interval(msg_id, 0, now)
            else:
                self.set_interval(msg_id, 1e6 / rate_hz, now)
        return True

    # -- what to send -----------------------------------------------------------------
    def due(self, now: float) -> list[int]:
        """The messages due at ``now`` (HEARTBEAT first if due), each rescheduled once."""
        if now < self.next_due:
            return []
        out = []
        if now >= self.next_heartbeat:
            out.append(mav.MAVLINK_MSG_ID_HEARTBEAT)
            nxt = self.next_heartbeat + HEARTBEAT_INTERVAL_S
            self.next_heartbeat = nxt if nxt > now else now + HEARTBEAT_INTERVAL_S
        for msg_id, at in self._next.items():
            interval = self._interval[msg_id]
            if interval is not None and now >= at:
                out.append(msg_id)
                nxt = at + interval
                self._next[msg_id] = nxt if nxt > now else now + interval
        self._recompute()
        return out
