"""Helpers of the MAVLink tests: a vehicle in a thread behind the real transport, a pymavlink
ground station, bounded waits. Real sockets on 127.0.0.1 only."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

import math
import threading
import time
from contextlib import contextmanager

from pymavlink import mavutil

from model.units import Home
from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.endpoints import parse_endpoint
from protocol.mavlink.flavour import get_flavour
from protocol.mavlink.transport import MavlinkTransport
from sitl.runtime.clock import make_clock
from sitl.runtime.config import Config
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import Simulation, build_vehicle

HOME = Home(37.4106, -6.0023, 12.0)
_KEPT = {"COMMAND_ACK", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT", "PARAM_VALUE",
         "STATUSTEXT", "MISSION_ITEM_REACHED", "AUTOPILOT_VERSION", "MESSAGE_INTERVAL", "HOME_POSITION", "TIMESYNC",
         "PING", "FILE_TRANSFER_PROTOCOL"}
"""Messages a wait for something else keeps for a later recv."""
NAN = float("nan")


def wait_until(predicate, timeout: float, interval: float = 0.02, what: str = "condition"):
    """Poll ``predicate`` until it returns something truthy; AssertionError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


class Observer(Participant):
    """Records the vehicle's events; runs probes in the simulation thread for the test thread."""

    name = "observer"

    def __init__(self) -> None:
        self.events = []
        self._lock = threading.Lock()

    def after_step(self, sim, events) -> None:
        if events:
            with self._lock:
                self.events.extend(events)

    def events_of(self, kind):
        with self._lock:
            return [e for e in self.events if isinstance(e, kind)]


class SimThread:
    """A Simulation with the MAVLink transport, run in a background thread."""

    def __init__(self, endpoints=("udpin:127.0.0.1:0",), flavour="px4", speedup=10.0, config=None,
                 home=HOME, robot_id=1, extra=()) -> None:
        self.config = config or Config()
        self.vehicle = build_vehicle(self.config, home=home, robot_id=robot_id)
        self.transport = MavlinkTransport([parse_endpoint(e) for e in endpoints], get_flavour(flavour))
        self.observer = Observer()
        self.sim = Simulation(self.vehicle, make_clock(self.config.period_s, speedup),
                              [self.transport, self.observer, *extra])
        self.thread = threading.Thread(target=self._run, name="sim", daemon=True)
        self.report = None
        self.error = None

    def _run(self) -> None:
        try:
            self.report = self.sim.run()
        except BaseException as exc:  # surfaced by stop()
            self.error = exc

    def start(self) -> "SimThread":
        self.thread.start()
        wait_until(lambda: len(self.transport.bound) == len(self.transport.endpoints) or self.error, 10,
                   what="the transport to open")
        if self.error:
            raise self.error
        return self

    def port(self, index: int = 0) -> int:
        return self.transport.bound[index][1]

    def probe(self, fn, timeout: float = 5.0):
        """``fn(vehicle)`` evaluated in the simulation thread; its result."""
        done = threading.Event()
        box = {}

        def run(vehicle):
            try:
                box["value"] = fn(vehicle)
            except BaseException as exc:
                box["error"] = exc
            done.set()

        self.sim.call_soon(run)
        if not done.wait(timeout):
            raise AssertionError("the simulation thread did not answer")
        if "error" in box:
            raise box["error"]
        return box["value"]

    def link(self, fn, timeout: float = 5.0):
        """``fn(link)`` in the simulation thread."""
        return self.probe(lambda _v: fn(self.transport.link), timeout)

    def stop(self) -> None:
        self.sim.stop("test done")
        self.thread.join(timeout=10)
        if self.error:
            raise self.error

    def __enter__(self) -> "SimThread":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class Gcs:
    """A pymavlink ground station on its own UDP socket (udpout to the vehicle's udpin)."""

    def __init__(self, port: int | None = None, system_id: int = 255, component_id: int = 190,
                 url: str | None = None) -> None:
        url = url or f"udpout:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(url, source_system=system_id, source_component=component_id,
                                               dialect="common")
        self.mav = self.conn.mav
        self.target_system = 1
        self.backlog = []

    @classmethod
    def listening(cls, **kw) -> "Gcs":
        """A ground station listening on a free UDP port of 127.0.0.1 (see ``port``), as QGC does on 14550."""
        return cls(url="udpin:127.0.0.1:0", **kw)

    @property
    def port(self) -> int:
        return self.conn.port.getsockname()[1]

    def close(self) -> None:
        self.conn.close()

    def flush(self, seconds: float = 0.1) -> None:
        """Forget what arrived so far (stale requests and answers)."""
        self.backlog.clear()
        self.collect(seconds)

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def connect(self, timeout: float = 10.0):
        """Say hello and wait for the vehicle's heartbeat."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.heartbeat()
            hb = self.recv("HEARTBEAT", timeout=0.5)
            if hb is not None:
                self.target_system = hb.get_srcSystem()
                return hb
        raise AssertionError("no HEARTBEAT from the vehicle")

    def recv(self, types=None, timeout: float = 2.0, cond=None):
        """The next message of ``types`` (str or list) satisfying ``cond``, or None after ``timeout``."""
        if isinstance(types, str):
            types = [types]
        for i, msg in enumerate(self.backlog):
            if (types is None or msg.get_type() in types) and (cond is None or cond(msg)):
                del self.backlog[i]
                return msg
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if (types is None or msg.get_type() in types) and (cond is None or cond(msg)):
                return msg
            if msg.get_type() in _KEPT:
                self.backlog.append(msg)
                del self.backlog[:-200]

    def collect(self, seconds: float) -> list:
        out = []
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.1)
            if msg is not None and msg.get_type() != "BAD_DATA":
                out.append(msg)
        return out

    def command(self, command: int, *params, timeout: float = 3.0, confirmation: int = 0):
        """COMMAND_LONG and its COMMAND_ACK (None if none came)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target_system, 1, command, confirmation, *p)
        return self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == command)

    def command_int(self, command: int, frame: int, params=(), x=0, y=0, z=0.0, timeout: float = 3.0):
        p = list(params) + [0.0] * (4 - len(params))
        self.mav.command_int_send(self.target_system, 1, frame, command, 0, 0, *p, x, y, z)
        return self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == command)

    def set_mode(self, flavour: str, name: str):
        """DO_SET_MODE by the flavour's mode name (PX4: LOITER, MISSION, ...; ArduPilot: GUIDED, AUTO, ...)."""
        if flavour == "ardupilot":
            from protocol.mavlink.flavour import COPTER_MODES
            return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODES[name])
        base, main, sub = mavutil.px4_map[name]
        return self.command(mav.MAV_CMD_DO_SET_MODE, base, main, sub)

    # -- missions --------------------------------------------------------------------------
    def upload(self, items, timeout: float = 10.0, item_timeout: float = 0.5, retries: int = 40,
               legacy: bool = False):
        """Upload ``items`` (MISSION_ITEM_INT messages, seq set) the way the protocol says; the final MISSION_ACK.

        Resends the count or the last item when nothing comes back within
        ``item_timeout`` (a GCS's own timeout), answers every request.
        """
        count = len(items)
        self.mav.mission_count_send(self.target_system, 1, count, 0)
        last_sent = None
        tries = 0
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=item_timeout)
            if msg is None:
                tries += 1
                if tries > retries:
                    return None
                if last_sent is None:
                    self.mav.mission_count_send(self.target_system, 1, count, 0)
                else:
                    self._send_item(items[last_sent], legacy)
                continue
            tries = 0
            if msg.get_type() == "MISSION_ACK":
                return msg
            if getattr(msg, "mission_type", 0) != 0:
                continue
            if 0 <= msg.seq < count:
                last_sent = msg.seq
                self._send_item(items[msg.seq], legacy)
        return None

    def _send_item(self, item, legacy: bool) -> None:
        item.target_system = self.target_system
        item.target_component = 1
        if legacy:
            global_frame = item.frame in (0, 3, 5, 6)
            x = item.x / 1e7 if global_frame else item.x
            y = item.y / 1e7 if global_frame else item.y
            frame = {5: 0, 6: 3}.get(item.frame, item.frame)
            self.mav.mission_item_send(self.target_system, 1, item.seq, frame, item.command, item.current,
                                       item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                                       x, y, item.z, 0)
        else:
            self.mav.send(item)

    def download(self, timeout: float = 10.0, item_timeout: float = 0.5, mission_type: int = 0):
        """The vehicle's mission as MISSION_ITEM_INT messages (None on failure)."""
        deadline = time.monotonic() + timeout
        count = None
        while count is None and time.monotonic() < deadline:
            self.mav.mission_request_list_send(self.target_system, 1, mission_type)
            msg = self.recv("MISSION_COUNT", timeout=item_timeout)
            if msg is not None:
                count = msg.count
        if count is None:
            return None
        items = []
        while len(items) < count and time.monotonic() < deadline:
            self.mav.mission_request_int_send(self.target_system, 1, len(items), mission_type)
            msg = self.recv("MISSION_ITEM_INT", timeout=item_timeout, cond=lambda m: m.seq == len(items))
            if msg is not None:
                items.append(msg)
        if len(items) < count:
            return None
        self.mav.mission_ack_send(self.target_system, 1, mav.MAV_MISSION_ACCEPTED, mission_type)
        return items


def item(seq, command, x=0, y=0, z=0.0, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p1=0.0, p2=0.0, p3=0.0,
         p4=0.0, current=0, autocontinue=1):
    """A MISSION_ITEM_INT (x, y in 1e-7 degree for global frames)."""
    return mav.MAVLink_mission_item_int_message(1, 1, seq, frame, command, current, autocontinue, p1, p2, p3, p4,
                                                int(x), int(y), float(z), 0)


def geo(home: Home, north_m: float, east_m: float) -> tuple[int, int]:
    """(lat_e7, lon_e7) of a point north/east of ``home``."""
    lat, lon = home.to_geographic(north_m * 1e3, -east_m * 1e3)
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def waypoint(seq, home: Home, north_m, east_m, alt_m, hold=0.0, radius=0.0, yaw=NAN):
    lat, lon = geo(home, north_m, east_m)
    return item(seq, mav.MAV_CMD_NAV_WAYPOINT, lat, lon, alt_m, p1=hold, p2=radius, p4=yaw)


def speed(seq, m_s):
    return item(seq, mav.MAV_CMD_DO_CHANGE_SPEED, frame=mav.MAV_FRAME_MISSION, p1=1.0, p2=m_s, p3=-1.0)


def position_of(vehicle):
    x, y, z = vehicle.airframe.outputs()[:3]
    return x, y, z


def model_xy(home: Home, lat_e7: int, lon_e7: int):
    x, y, _ = home.to_model(lat_e7 / 1e7, lon_e7 / 1e7, 0.0)
    return x, y


def distance_mm(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


@contextmanager
def running(**kw):
    sim = SimThread(**kw).start()
    try:
        yield sim
    finally:
        sim.stop()
