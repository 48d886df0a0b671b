"""One Rerun recording of a whole fleet: every vehicle under ``/vehicles/<id>/``, one 3D view.

The layout's own convention (:mod:`sitl.runtime.recording.layout`: a fleet puts each
vehicle's tree under ``vehicle_root(id)`` and draws it in ``VEHICLE_COLORS[k]``), with the
layout's entity names below each root (timeline ``sim_time``):

``/vehicles/<id>/world``                 static Transform3D: where this vehicle's home lies in the
                                         fleet's common frame (the first home's model frame: x North,
                                         y West, z Up, m), so every vehicle shows in one 3D view
``/vehicles/<id>/world/home``            static point, labelled with the robot id
``/vehicles/<id>/world/helicopter``      Transform3D per control period, in the vehicle's own frame,
                                         with a helicopter drawn below it in the vehicle's colour
``/vehicles/<id>/world/trail``           the path flown (the layout's trail, in the vehicle's colour)
``/vehicles/<id>/outputs/position`` ...  the 13 outputs by quantity, physical units (as the single
                                         vehicle's ``/outputs/...``: position, velocity, attitude, rates, rotor)
``/vehicles/<id>/inputs``                the 5 inputs, servo units
``/vehicles/<id>/events/<source>``       the vehicle's events (``vehicle``) and its transports'
``/events/separation``                   near misses (WARN) and collisions (ERROR) between vehicles
``/fleet/min_separation``                the smallest hub distance between any two vehicles, m

The step path appends references to a list; a writer thread turns each
batch (every :attr:`FleetRecorder.flush_interval_s` of wall time, or every
``lockstep_batch`` steps) into ``send_columns`` calls, one per entity. A paced
file (a second's small chunks at a time: some 8 per vehicle a second) is
written without its chunk index and compacted at close, as the single
vehicle's (:class:`~sitl.runtime.recording.recorder.StreamSinks`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Sequence

import numpy as np

from model.units import RAD_PER_STEP
from sitl.core.events import Event
from sitl.runtime.config import RecordingSettings
from sitl.runtime.fleet import Fleet, FleetParticipant
from sitl.runtime.recording import emit
from sitl.runtime.recording import layout as L
from sitl.runtime.recording.recorder import LEVELS, StreamSinks, describe_event, open_stream
from sitl.runtime.separation import Encounter, EncounterKind

__all__ = ["FleetRecorder", "make_fleet_recorder", "vehicle_path", "SEPARATION_EVENTS", "MIN_SEPARATION"]

log = logging.getLogger("sitl.fleet")

SEPARATION_EVENTS = "/events/separation"
MIN_SEPARATION = "/fleet/min_separation"
_NS_PER_MS = 1_000_000


def vehicle_path(robot_id: int, part: str = "") -> str:
    """``/vehicles/<id>`` or ``/vehicles/<id>/<part>`` (``part`` without its leading slash)."""
    return L.vehicle_root(robot_id) + (f"/{part.lstrip('/')}" if part else "")


def _blueprint(ids: Sequence[int]):
    import rerun as rr
    import rerun.blueprint as rrb

    history = rrb.VisibleTimeRanges([rrb.VisibleTimeRange(
        L.TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())])
    scene = rrb.Spatial3DView(name="Fleet (x North, y West, z Up; m)", origin="/", contents=["+ /vehicles/**"],
                              overrides={vehicle_path(i, L.TRAIL): history for i in ids})
    sep = rrb.TimeSeriesView(name="Minimum separation (m)", origin="/", contents=[f"+ {MIN_SEPARATION}"])
    only_z = rr.SeriesLines.from_fields(visible_series=[False, False, True])  # of x, y, z
    heights = rrb.TimeSeriesView(name="Heights (m)", origin="/",
                                 contents=[f"+ {vehicle_path(i, L.OUTPUT_POSITION)}" for i in ids],
                                 overrides={vehicle_path(i, L.OUTPUT_POSITION): only_z for i in ids})
    events = rrb.TextLogView(name="Events", origin="/", contents=["+ /events/**", "+ /vehicles/**"])
    # as the single vehicle's: sim_time active and following the data (a finished file opens at
    # its end, every plot full), the side panels collapsed so the views get the room
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(scene, events, row_shares=[3, 1]),
                                        rrb.Vertical(sep, heights)),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline=L.TIMELINE, play_state="following", state="collapsed"))


class FleetRecorder(StreamSinks, FleetParticipant):
    """Records the fleet to an .rrd file and/or a live viewer (see the module's layout)."""

    name = "fleet recorder"
    what = "fleet recording"
    _log = log

    def __init__(self, path=None, *, spawn: bool = False, connect: str | None = None,
                 flush_interval_s: float = 1.0, lockstep_batch: int = 4096, spawn_port: int = 9876) -> None:
        self._choose_sinks(path, spawn, connect, spawn_port)
        self.flush_interval_s = flush_interval_s
        self.lockstep_batch = lockstep_batch
        self._ids: list[int] = []
        self._rows: list = []
        self._texts: dict[str, list] = {}
        self._pending: list = []
        self._lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue(maxsize=8)
        self._batch_limit = lockstep_batch
        self._next_flush = 0.0
        self._period_ms = 50
        self._steps = 0
        self._trail_last: list = []

    # -- lifecycle -----------------------------------------------------------------------
    def start(self, fleet: Fleet) -> None:
        self._run = fleet
        self._ids = [m.robot_id for m in fleet.members]
        self._trail_last = [None] * len(self._ids)
        self._period_ms = fleet.period_ms
        lockstep = getattr(fleet.clock, "speedup", 0.0) == 0
        self._batch_limit = self.lockstep_batch if lockstep else 1 << 30
        self._compact_at_close = self.path is not None and not lockstep  # paced: a second's chunks at a time
        self.rec = rec = open_stream(self.path, self.spawn, self.spawn_port, self.url,
                                     lambda: _blueprint(self._ids), footer=not self._compact_at_close)
        import rerun as rr  # (after open_stream: see there)

        rec.log("/", rr.ViewCoordinates.FLU, static=True)
        for k, member in enumerate(fleet.members):
            rid = member.robot_id
            color = L.VEHICLE_COLORS[k % len(L.VEHICLE_COLORS)]
            world = vehicle_path(rid, L.WORLD)
            rec.log(world, rr.Transform3D(translation=[v / 1e3 for v in member.offset_mm]), static=True)
            rec.log(vehicle_path(rid, L.HOME), rr.Points3D([[0.0, 0.0, 0.0]], radii=0.15, colors=[(20, 180, 60)],
                                                           labels=[f"home {rid}"]), static=True)
            heli = vehicle_path(rid, L.HELICOPTER)
            rec.log(f"{heli}/fuselage", rr.Ellipsoids3D(centers=[[0.05, 0.0, 0.0]], half_sizes=[[0.45, 0.16, 0.2]],
                                                        colors=[color], fill_mode="Solid", labels=[f"robot {rid}"],
                                                        show_labels=True), static=True)
            rec.log(f"{heli}/rotor", rr.Ellipsoids3D(centers=[[0.0, 0.0, 0.33]], half_sizes=[[0.9, 0.9, 0.01]],
                                                     colors=[(120, 120, 120, 90)], fill_mode="Solid"), static=True)
            rec.log(vehicle_path(rid, L.TRAIL), rr.LineStrips3D.from_fields(colors=[color], radii=[-2.0]),
                    static=True)  # radius in UI points, as the single vehicle's trail
            for path, names in L.SERIES_GROUPS.items():
                rec.log(vehicle_path(rid, path), rr.SeriesLines(names=[f"{rid} {n} ({L.UNITS[n]})" for n in names],
                                                                colors=[color] * len(names)), static=True)
        rec.log(MIN_SEPARATION, rr.SeriesLines(names="minimum separation (m)", colors=[(214, 39, 40)]), static=True)
        fleet.recorder = self
        self._start_writer("fleet-recorder")
        self._next_flush = time.monotonic() + self.flush_interval_s
        for m in fleet.members:
            v = m.vehicle
            self._text(vehicle_path(v.robot_id, L.event_path("vehicle")), 0,
                       f"recording started: robot {v.robot_id}, home {v.home.lat_deg:.7f} {v.home.lon_deg:.7f}",
                       "INFO")
        self._record_row(fleet)

    def close(self, fleet: Fleet) -> None:
        if self.rec is None:
            return
        reason = fleet.stop_reason or "done"
        for m in fleet.members:  # where each vehicle's "recording started" is
            self._text(vehicle_path(m.vehicle.robot_id, L.event_path("vehicle")), self._steps * self._period_ms,
                       f"recording finished ({reason})", "INFO")
        self._flush()
        self._finish(_blueprint(self._ids))
        self.rec = None

    # -- the step path ----------------------------------------------------------------------
    def _record_row(self, fleet: Fleet) -> None:
        members = fleet.members
        self._steps = members[0].vehicle.steps
        self._rows.append((self._steps, [m.vehicle.airframe.outputs() for m in members],
                           [m.vehicle.airframe.inputs() for m in members], fleet.monitor.current_min_m))

    def after_step(self, fleet: Fleet, events: Sequence[list[Event]], encounters: list[Encounter]) -> None:
        self._record_row(fleet)
        for rid, evs in zip(self._ids, events):
            for e in evs:
                text, level = describe_event(e)
                self._text(vehicle_path(rid, L.event_path("vehicle")), e.time_ms, text, level)
        t_ms = self._steps * self._period_ms
        for e in encounters:
            a, b = self._ids[e.a], self._ids[e.b]
            if e.kind is EncounterKind.COLLISION:
                self._text(SEPARATION_EVENTS, t_ms, f"collision: robots {a} and {b} {e.distance_m:.2f} m apart, "
                           f"closing at {e.closing_speed_m_s:.2f} m/s", "ERROR")
            else:
                self._text(SEPARATION_EVENTS, t_ms, f"near miss: robots {a} and {b} {e.distance_m:.2f} m apart",
                           "WARN")
        if self._pending:
            self._take_pending()
        if len(self._rows) >= self._batch_limit or time.monotonic() >= self._next_flush:
            self._flush()

    def _text(self, path: str, time_ms: int, text: str, level: str) -> None:
        self._texts.setdefault(path, []).append((time_ms * _NS_PER_MS, text, level))

    # -- the event log the vehicles' transports see --------------------------------------------
    def log_vehicle_event(self, robot_id: int, text: str, level: str = "INFO", source: str = "transport",
                          time_s: float | None = None) -> None:
        """A transport's event, filed under ``/vehicles/<robot_id>/events/<source>`` (thread-safe)."""
        level = level.upper()
        level = "WARN" if level == "WARNING" else (level if level in LEVELS else "INFO")
        time_ms = None if time_s is None else int(round(time_s * 1000))
        with self._lock:
            self._pending.append((vehicle_path(robot_id, L.event_path(source)), str(text), level, time_ms))

    def log_event(self, text: str, level: str = "INFO", source: str = "fleet", time_s: float | None = None) -> None:
        """A fleet-wide event under ``/events/<source>`` (thread-safe)."""
        level = level.upper()
        level = "WARN" if level == "WARNING" else (level if level in LEVELS else "INFO")
        time_ms = None if time_s is None else int(round(time_s * 1000))
        with self._lock:
            self._pending.append((L.event_path(source), str(text), level, time_ms))

    def log_error(self, code: int, detail: int = 0, *, source: str = "fleet", context: str = "",
                  reason: str | None = None) -> None:
        from sitl.core.errors import describe

        prefix = f"{context}: " if context else ""
        self.log_event(f"{prefix}DSP error {code} (detail {detail}): {reason or describe(code)}", "ERROR", source)

    def _take_pending(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        now_ms = self._steps * self._period_ms
        for path, text, level, time_ms in pending:
            self._text(path, now_ms if time_ms is None else time_ms, text, level)

    def _flush(self) -> None:
        if self._pending:
            self._take_pending()
        batch = (self._rows, self._texts)
        self._rows, self._texts = [], {}
        self._next_flush = time.monotonic() + self.flush_interval_s
        if self._writer is not None and self._writer.is_alive():
            self._queue.put(batch)

    # -- the writer thread -----------------------------------------------------------------
    def _write(self, batch: tuple[list, dict]) -> None:
        import rerun as rr

        rows, texts = batch
        rec = self.rec
        if rows:
            steps_t, out_t, inp_t, min_t = zip(*rows)
            steps = np.array(steps_t, dtype=np.int64)
            time_ns = steps * self._period_ms * _NS_PER_MS
            idx = emit.time_indexes(time_ns)
            out = np.array(out_t, dtype=np.float64)            # (n, N, 13) model units
            inp = np.array(inp_t, dtype=np.float64)            # (n, N, 5)
            out[:, :, 0:6] /= 1e3
            out[:, :, 6:12] *= RAD_PER_STEP
            for k, rid in enumerate(self._ids):
                rec.send_columns(vehicle_path(rid, L.HELICOPTER), indexes=idx, columns=rr.Transform3D.columns(
                    translation=out[:, k, 0:3].astype(np.float32),
                    quaternion=L.quaternions(out[:, k, 6], out[:, k, 7], out[:, k, 8]).astype(np.float32)))
                emit.send_outputs(rec, idx, out[:, k, :].T, root=vehicle_path(rid))
                emit.send_scalars(rec, vehicle_path(rid, L.INPUTS), idx, inp[:, k, :])
                self._trail_last[k] = emit.send_trail(rec, time_ns, out[:, k, 0:3], self._trail_last[k],
                                                      path=vehicle_path(rid, L.TRAIL))
            mins = np.array(min_t, dtype=np.float64)
            if np.isfinite(mins).any():
                emit.send_scalars(rec, MIN_SEPARATION, idx, mins)
        for path, rows_t in texts.items():
            emit.send_text(rec, path, [t[0] for t in rows_t], [t[1] for t in rows_t], [t[2] for t in rows_t])
        self._flush_stream(5.0)


def make_fleet_recorder(settings: RecordingSettings) -> FleetRecorder:
    """The fleet recorder the ``[recording]`` section asks for."""
    return FleetRecorder(settings.path or None, spawn=settings.spawn, connect=settings.connect or None)
