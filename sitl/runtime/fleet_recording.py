"""One Rerun recording of a whole fleet: every vehicle under ``/vehicles/<id>/``, one 3D view.

Layout (timelines ``sim_time`` and ``step`` as in :mod:`sitl.runtime.recording.layout`):

``/world/vehicles/<id>``           Transform3D per control period: the vehicle's true position in the
                                   fleet's common frame (the first home's model frame: x North, y West,
                                   z Up, m) and its attitude; a static helicopter marker below it
``/world/homes``                   static points: every home, labelled with its robot id
``/vehicles/<id>/outputs``         the 13 outputs (x .. Wr) in physical units, the vehicle's own frame
``/vehicles/<id>/inputs``          the 5 inputs, servo units
``/vehicles/<id>/events/<source>`` the vehicle's events (``vehicle``) and its transports' (``dsp``, ``mavlink``)
``/events/separation``             near misses (WARN) and collisions (ERROR) between vehicles
``/fleet/min_separation``          the smallest hub distance between any two vehicles, m

The step path appends references to a list; a writer thread turns each
batch (every :attr:`FleetRecorder.flush_interval_s` of wall time, or every
``lockstep_batch`` steps) into ``send_columns`` calls, one per entity.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections.abc import Sequence

import numpy as np

from model.params import INPUT_NAMES, OUTPUT_NAMES
from model.units import RAD_PER_STEP
from sitl.core.events import Event
from sitl.core.separation import Collision, NearMiss
from sitl.runtime.config import RecordingSettings
from sitl.runtime.fleet import Fleet, FleetParticipant
from sitl.runtime.participant import UserError
from sitl.runtime.recording import emit
from sitl.runtime.recording import layout as L
from sitl.runtime.recording.recorder import LEVELS, _describe_event, check_output_path, viewer_url
from sitl.runtime.separation import Encounter, EncounterKind

__all__ = ["FleetRecorder", "make_fleet_recorder", "vehicle_path", "SEPARATION_EVENTS", "MIN_SEPARATION",
           "FLEET_WORLD"]

log = logging.getLogger("sitl.fleet")

FLEET_WORLD = "/world"
SEPARATION_EVENTS = "/events/separation"
MIN_SEPARATION = "/fleet/min_separation"
_NS_PER_MS = 1_000_000
_STOP = object()
_PALETTE = [(230, 180, 40), (31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189),
            (255, 127, 14), (140, 86, 75), (227, 119, 194), (23, 190, 207), (188, 189, 34)]


def vehicle_path(robot_id: int, part: str = "") -> str:
    """``/vehicles/<id>`` or ``/vehicles/<id>/<part>``."""
    return f"/vehicles/{robot_id}" + (f"/{part}" if part else "")


def _blueprint(ids: Sequence[int]):
    import rerun.blueprint as rrb

    scene = rrb.Spatial3DView(name="Fleet (x North, y West, z Up; m)", origin=FLEET_WORLD)
    sep = rrb.TimeSeriesView(name="Minimum separation (m)", origin="/", contents=[f"+ {MIN_SEPARATION}"])
    heights = rrb.TimeSeriesView(name="Outputs", origin="/", contents=[f"+ /vehicles/*/outputs"])
    events = rrb.TextLogView(name="Events", origin="/", contents=["+ /events/**", "+ /vehicles/**"])
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(scene, events, row_shares=[3, 1]),
                                        rrb.Vertical(sep, heights)), collapse_panels=False)


class FleetRecorder(FleetParticipant):
    """Records the fleet to an .rrd file and/or a live viewer (see the module's layout)."""

    name = "fleet recorder"

    def __init__(self, path=None, *, spawn: bool = False, connect: str | None = None,
                 flush_interval_s: float = 1.0, lockstep_batch: int = 4096, spawn_port: int = 9876) -> None:
        if path is None and not spawn and not connect:
            raise UserError("nothing to record to: give a file, --rerun or --rerun-connect")
        self.path = check_output_path(path) if path is not None else None
        self.url = viewer_url(connect) if connect else None
        self.spawn = spawn
        self.spawn_port = spawn_port
        self.flush_interval_s = flush_interval_s
        self.lockstep_batch = lockstep_batch
        self.rec = None
        self.error: BaseException | None = None
        self._ids: list[int] = []
        self._rows: list = []
        self._texts: dict[str, list] = {}
        self._pending: list = []
        self._lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue(maxsize=8)
        self._writer: threading.Thread | None = None
        self._batch_limit = lockstep_batch
        self._next_flush = 0.0
        self._period_ms = 50
        self._steps = 0

    # -- lifecycle -----------------------------------------------------------------------
    def start(self, fleet: Fleet) -> None:
        import rerun as rr

        self._ids = [m.robot_id for m in fleet.members]
        self._period_ms = fleet.period_ms
        self._batch_limit = self.lockstep_batch if getattr(fleet.clock, "speedup", 0.0) == 0 else 1 << 30
        self.rec = rec = rr.RecordingStream(L.APPLICATION_ID, recording_id=uuid.uuid4())
        sinks = []
        if self.spawn:
            rec.spawn(port=self.spawn_port, connect=False)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{self.spawn_port}/proxy"))
        if self.url:
            sinks.append(rr.GrpcSink(self.url))
        if self.path is not None:
            sinks.append(rr.FileSink(str(self.path)))
        try:
            rec.set_sinks(*sinks, default_blueprint=_blueprint(self._ids))
        except Exception as exc:
            raise UserError(f"recording: {exc}") from None
        rec.log(FLEET_WORLD, rr.ViewCoordinates.FLU, static=True)
        homes = np.array([m.offset_mm for m in fleet.members], dtype=np.float32) / 1e3
        rec.log(f"{FLEET_WORLD}/homes", rr.Points3D(homes, radii=0.15, colors=[(20, 180, 60)],
                                                    labels=[f"home {i}" for i in self._ids]), static=True)
        for k, rid in enumerate(self._ids):
            color = _PALETTE[k % len(_PALETTE)]
            base = f"{FLEET_WORLD}/vehicles/{rid}"
            rec.log(f"{base}/fuselage", rr.Ellipsoids3D(centers=[[0.05, 0.0, 0.0]], half_sizes=[[0.45, 0.16, 0.2]],
                                                        colors=[color], fill_mode="Solid", labels=[f"robot {rid}"],
                                                        show_labels=True), static=True)
            rec.log(f"{base}/rotor", rr.Ellipsoids3D(centers=[[0.0, 0.0, 0.33]], half_sizes=[[0.9, 0.9, 0.01]],
                                                     colors=[(120, 120, 120, 90)], fill_mode="Solid"), static=True)
            rec.log(vehicle_path(rid, "outputs"), rr.SeriesLines(
                names=[f"{rid} {n} ({L.UNITS[n]})" for n in OUTPUT_NAMES]), static=True)
            rec.log(vehicle_path(rid, "inputs"), rr.SeriesLines(
                names=[f"{rid} {n} (servo units)" for n in INPUT_NAMES]), static=True)
        rec.log(MIN_SEPARATION, rr.SeriesLines(names="minimum separation (m)", colors=[(214, 39, 40)]), static=True)
        fleet.recorder = self
        self._writer = threading.Thread(target=self._write_loop, name="fleet-recorder", daemon=True)
        self._writer.start()
        self._next_flush = time.monotonic() + self.flush_interval_s
        for m in fleet.members:
            v = m.vehicle
            self._text(vehicle_path(v.robot_id, "events/vehicle"), 0,
                       f"recording started: robot {v.robot_id}, home {v.home.lat_deg:.7f} {v.home.lon_deg:.7f}",
                       "INFO")
        self._record_row(fleet)

    def close(self, fleet: Fleet) -> None:
        if self.rec is None:
            return
        reason = fleet.stop_reason or "done"
        self._text(SEPARATION_EVENTS, self._steps * self._period_ms, f"recording finished ({reason})", "INFO")
        self._flush()
        self._queue.put(_STOP)
        if self._writer is not None:
            self._writer.join()
        self.rec.flush(timeout_sec=10.0)
        self.rec.disconnect()
        self.rec = None
        if self.error is not None:
            log.error("fleet recording was incomplete: %s", self.error)

    # -- the step path ----------------------------------------------------------------------
    def _record_row(self, fleet: Fleet) -> None:
        pos, _ = fleet.positions_m()
        members = fleet.members
        self._steps = members[0].vehicle.steps
        self._rows.append((self._steps, pos, [m.vehicle.airframe.outputs() for m in members],
                           [m.vehicle.airframe.inputs() for m in members], fleet.monitor.current_min_m))

    def after_step(self, fleet: Fleet, events: Sequence[list[Event]], encounters: list[Encounter]) -> None:
        self._record_row(fleet)
        for rid, evs in zip(self._ids, events):
            for e in evs:
                text, level = _describe(e)
                self._text(vehicle_path(rid, "events/vehicle"), e.time_ms, text, level)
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
        self._texts.setdefault(path, []).append((time_ms * _NS_PER_MS, time_ms // self._period_ms, text, level))

    # -- the event log the vehicles' transports see --------------------------------------------
    def log_vehicle_event(self, robot_id: int, text: str, level: str = "INFO", source: str = "transport",
                          time_s: float | None = None) -> None:
        """A transport's event, filed under ``/vehicles/<robot_id>/events/<source>`` (thread-safe)."""
        level = level.upper()
        level = "WARN" if level == "WARNING" else (level if level in LEVELS else "INFO")
        time_ms = None if time_s is None else int(round(time_s * 1000))
        with self._lock:
            self._pending.append((L.event_path(source).replace(L.EVENTS, vehicle_path(robot_id, "events"), 1),
                                  str(text), level, time_ms))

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
    def _write_loop(self) -> None:
        while True:
            batch = self._queue.get()
            if batch is _STOP:
                return
            if self.error is not None:
                continue
            try:
                self._write(*batch)
            except BaseException as exc:  # keep draining so the simulation never blocks on the queue
                self.error = exc
                log.exception("fleet recording failed; the rest of the flight is not recorded")

    def _write(self, rows: list, texts: dict) -> None:
        import rerun as rr

        rec = self.rec
        if rows:
            steps_t, pos_t, out_t, inp_t, min_t = zip(*rows)
            steps = np.array(steps_t, dtype=np.int64)
            idx = emit.time_indexes(steps * self._period_ms * _NS_PER_MS, steps)
            pos = np.array(pos_t, dtype=np.float64)            # (n, N, 3) m, common frame
            out = np.array(out_t, dtype=np.float64)            # (n, N, 13) model units
            inp = np.array(inp_t, dtype=np.float64)            # (n, N, 5)
            out[:, :, 0:6] /= 1e3
            out[:, :, 6:12] *= RAD_PER_STEP
            for k, rid in enumerate(self._ids):
                rec.send_columns(f"{FLEET_WORLD}/vehicles/{rid}", indexes=idx, columns=rr.Transform3D.columns(
                    translation=pos[:, k, :].astype(np.float32),
                    quaternion=L.quaternions(out[:, k, 6], out[:, k, 7], out[:, k, 8]).astype(np.float32)))
                emit.send_scalars(rec, vehicle_path(rid, "outputs"), idx, out[:, k, :])
                emit.send_scalars(rec, vehicle_path(rid, "inputs"), idx, inp[:, k, :])
            mins = np.array(min_t, dtype=np.float64)
            if np.isfinite(mins).any():
                emit.send_scalars(rec, MIN_SEPARATION, idx, mins)
        for path, rows_t in texts.items():
            emit.send_text(rec, path, [t[0] for t in rows_t], [t[1] for t in rows_t],
                           [t[2] for t in rows_t], [t[3] for t in rows_t])
        rec.flush(timeout_sec=5.0)


def _describe(e: Event) -> tuple[str, str]:
    if isinstance(e, Collision):
        return e.describe(), "ERROR"
    if isinstance(e, NearMiss):
        return e.describe(), "WARN"
    return _describe_event(e)


def make_fleet_recorder(settings: RecordingSettings) -> FleetRecorder:
    """The fleet recorder the ``[recording]`` section asks for."""
    return FleetRecorder(settings.path or None, spawn=settings.spawn, connect=settings.connect or None)
