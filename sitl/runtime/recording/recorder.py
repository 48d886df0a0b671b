"""The recorder: a participant that streams the flight to Rerun (a file, a viewer, or both).

The step path stays cheap. Each step's row -- what the vehicle says of itself
that step: the airframe's outputs (the truth), its estimated outputs, inputs
and reference, the true and the estimated wind, the buffer fill and capacity
(read from the vehicle's configuration: a retune shows), the flow-control
flag, hover, flying, armed, saturated, health bits and failsafe stage, 59
doubles (:data:`model.kernel.record_layout.ROW`) -- goes into the batch's
buffer. The compiled airframe's step writes it in C
(:meth:`~model.kernel.airframe.CompiledMarvinAirframe.record_into`); the
vehicle's part of it (buffer, flags, health) changes only with an event (a
retuned capacity: a new ``config``), so ``after_step`` touches it only after
one -- this step's row and the next ones' -- and otherwise does a few
attribute checks (about 0.3 µs). For a Python airframe ``after_step`` packs
the row with one ``struct.pack_into``. In an event-driven run
(:class:`~sitl.runtime.batch.BatchRun`, as ``sitl-tools fly`` flies) the
recorder runs only on events and when its buffer is full
(:meth:`Recorder.attention_step`; after every step with a Python airframe),
and the rows in between are the ones the compiled steps wrote. The step's
events, usually none, become text rows. Nothing is copied from the vehicle at
start: a setting retuned in flight (buffer capacity, tolerances) is recorded
as the vehicle has it. Every batch (in lockstep every
:attr:`Recorder.lockstep_batch` steps, and in the per-step loop at least once
per :attr:`Recorder.flush_interval_s` of wall time) is handed over to a writer
thread through a bounded queue (a full queue makes the loop wait for the
writer: memory stays bounded; lockstep buffers are reused). The writer copies
the buffer by column, converts to physical units and sends the columns with
``send_columns`` (one call per entity per batch, each column built with the
SDK's arrow type; the slow series on change only and the derived ones
decimated, see :mod:`sitl.runtime.recording.layout`), then flushes the stream
so the file on disk is never more than about a second behind.

Every stop path finishes the file: :meth:`Recorder.close` (always called by
``Simulation.run``, also when the run ends by an exception) drains the queue,
flushes and disconnects, which writes the .rrd footer. The recorder installs
no signal handler: the command lines own the signals (``sitl`` turns
SIGINT/SIGTERM into a clean stop, ``sitl-tools`` into an interrupt that
unwinds through ``Simulation.run``). A paced recording (it flushes every
second: some 40 small chunks a second) is written without the footer's chunk
index, which Rerun keeps in memory until the file is closed (~300 bytes a
chunk: some 40 MiB per paced hour, measured), and compacted when
closed into large chunks, with the index, atomically (a file over
:data:`COMPACT_MAX_BYTES` is left as written: compacting reads it whole); if
the process dies first, the file as written holds everything up to the last
flush and is still readable (streamed). The fleet's recorder
(:mod:`sitl.runtime.fleet_recording`) shares this (:class:`StreamSinks`).

Failures: a viewer that cannot be there is refused when the recorder is made
(``--rerun`` without a display, ``--rerun-connect`` to an address where
nothing answers within half a second) with a
:class:`~sitl.runtime.participant.UserError`; a viewer that falls behind or
goes away later costs one warning and at most a quarter second per flush of
the writer thread, never the loop's pace. A sink that breaks (the file: disk
full) fails the recording: one line in the log, :attr:`Recorder.error` set,
and the run is stopped (it asked for a recording); ``sitl`` then exits 1.

Transports and tools add their own events with :meth:`Recorder.log_event`
and :meth:`Recorder.log_error` through ``sim.recorder`` (the
:class:`~sitl.runtime.participant.EventLog` the recorder sets when it
starts; its role makes the loop start it first and close it last).
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import threading
import time
import struct
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.kernel import record_layout
from model.units import RAD_PER_STEP
from sitl.core import events as ev
from sitl.core.errors import describe
from sitl.core.separation import Collision, NearMiss
from sitl.core.vehicle import FlightPhase
from sitl.runtime.participant import BackgroundThread, Participant, Role, UserError, threads_leave_signals_to_main
from sitl.runtime.recording import emit
from sitl.runtime.recording import layout as L

__all__ = ["Recorder", "StreamSinks", "check_output_path", "viewer_url", "compact_rrd", "LEVELS"]

log = logging.getLogger("sitl.runtime.recording")

LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
_NS_PER_MS = 1_000_000
_FLYING = (FlightPhase.FLYING, FlightPhase.LANDING)
_NO_WIND = (np.nan, np.nan, np.nan)
"""The estimated wind of a step whose estimator infers none."""
_FAULT_EVENTS = (ev.FaultChanged, ev.FailsafeEngaged, ev.FailsafeEnded, ev.Crashed, ev.WindChanged)
"""Events recorded on ``/events/faults`` rather than ``/events/vehicle``."""
_R = record_layout.ROW
_OUT, _EST = slice(_R["OUT_X"], _R["OUT_X"] + 13), slice(_R["EST_X"], _R["EST_X"] + 13)
_INP, _REF = slice(_R["SPC"], _R["SPC"] + 5), slice(_R["REF0"], _R["REF0"] + 11)
_WIND, _WIND_EST = slice(_R["WIND_X"], _R["WIND_X"] + 3), slice(_R["WIND_EST_X"], _R["WIND_EST_X"] + 3)
_STEP, _IDLE = _R["STEP"], _R["IDLE"]
_BUFFER = slice(_R["QUEUED"], _R["CAPACITY"] + 1)     # queued, capacity
_FLAGS = slice(_R["MAY_SEND"], _R["SATURATED"] + 1)   # may send, hover, flying, armed, saturated (layout.FLAG_NAMES)
_HEALTH = slice(_R["HEALTH"], _R["FAILSAFE"] + 1)     # health bits, failsafe stage
_VEHICLE = [_R[name] for name in record_layout.VEHICLE]
_WIDTH = len(_R)
_ROW = struct.Struct(f"{_WIDTH}d")
"""A recorded row (:data:`model.kernel.record_layout.ROW`, packed by :meth:`Recorder._record_row` for a
Python airframe, written by the compiled one's step): the 13 true outputs, the 13 estimated, the 5
inputs, the 11 of the reference, the true and the estimated wind (mm/s), then the step, idle, the
buffer, the flags and the health, all as doubles (flags 0/1)."""
_COMPACT_BELOW_ROWS = 512
"""A file written in batches of fewer rows than this (paced: a second's) is compacted at close."""
COMPACT_MAX_BYTES = 1 << 30
"""A file written footer-less larger than this is left as written at close (still readable, streamed):
compacting reads it whole into memory."""
_PACED_ROWS = 64
"""Rows a paced batch's buffer starts with (a second's at 50 ms; it doubles when outgrown)."""
_QUEUE_BATCHES = 2
"""Batches waiting for the writer at most (then the loop waits): bounds the recorder's memory."""


def check_output_path(path: str | os.PathLike) -> Path:
    """The output path if a recording can be written there, else :class:`UserError` naming why."""
    text = os.fspath(path)
    if not text.strip():
        raise UserError("recording path is empty")
    p = Path(text).expanduser()
    if p.is_dir():
        raise UserError(f"{p}: is a directory, not a file (give a FILE.rrd)")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise UserError(f"{p}: directory {parent} does not exist")
    if not parent.is_dir():
        raise UserError(f"{p}: {parent} is not a directory")
    existed = p.exists()
    try:
        with open(p, "ab"):
            pass
    except OSError as exc:
        raise UserError(f"{p}: cannot write there ({exc.strerror or exc})") from None
    if not existed:
        try:
            p.unlink()
        except OSError:
            pass
    return p


def viewer_url(addr: str) -> str:
    """A gRPC URL for the viewer at ``addr``: ``HOST:PORT``, ``http://HOST:PORT`` or a full
    ``rerun+http://HOST:PORT/proxy`` URL."""
    addr = addr.strip()
    if not addr:
        raise UserError("--rerun-connect: empty address")
    if addr.startswith(("rerun://", "rerun+http://", "rerun+https://")):
        return addr
    if addr.startswith(("http://", "https://")):
        scheme, rest = addr.split("://", 1)
        base = f"rerun+{scheme}://{rest.rstrip('/')}"
        return base if "/" in rest.rstrip("/") else base + "/proxy"
    if "://" in addr:
        raise UserError(f"--rerun-connect {addr}: expected HOST:PORT or a rerun+http:// URL")
    host, sep, port = addr.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--rerun-connect {addr}: expected HOST:PORT (e.g. 127.0.0.1:9876)")
    return f"rerun+http://{host or '127.0.0.1'}:{port}/proxy"


@dataclass
class _Batch:
    rows: np.ndarray                               # (capacity, _WIDTH): the first count rows are this batch's
    count: int
    texts: dict = field(default_factory=dict)      # source -> [(time_ns, text, level)]
    targets: list = field(default_factory=list)    # [(time_ns, box | None)]
    waypoints: list = field(default_factory=list)  # new ones: [(time_ns, position m, label)]
    frame: "L.SceneFrame | None" = None            # the mission outgrew the 3D view's frame: this one now
    flush: bool = False
    final: bool = False                            # the last batch (Recorder.close)


_STOP = object()


class StreamSinks:
    """Where a recorder's Rerun stream goes, and what a failing sink costs (the single vehicle's and
    the fleet's recorders share it).

    :meth:`_choose_sinks` (from ``__init__``) checks the sinks at once: a viewer that cannot be
    there (``spawn`` without a display, ``connect`` where nothing answers within
    :data:`_PROBE_S`) is a :class:`~sitl.runtime.participant.UserError` before anything runs.
    Later, a viewer that falls behind costs one warning and at most the flush's timeout; a sink
    that breaks (the file: disk full) fails the recording: one line in the log, :attr:`error` set,
    and the run recorded (``_run``, set at start: anything with ``stop(reason)``) is stopped.
    """

    what = "recording"
    """How the log names this recording."""
    _log = log

    def _choose_sinks(self, path, spawn: bool, connect: str | None, spawn_port: int) -> None:
        if path is None and not spawn and not connect:
            raise UserError("nothing to record to: give a file, --rerun or --rerun-connect")
        self.path = check_output_path(path) if path is not None else None
        self.url = viewer_url(connect) if connect else None
        self.spawn = spawn
        if spawn:
            _check_display()
        if self.url:
            _check_listening(self.url)
        self.spawn_port = spawn_port
        self.rec = None
        self.error: BaseException | None = None
        self._run = None
        self._viewer_warned = False
        self._compact_at_close = False  # written without its index in small chunks: compacted at close
        self._writer: threading.Thread | None = None

    # -- the writer thread: batches from the class's ``_queue`` to its ``_write(batch)`` ------------
    def _start_writer(self, name: str) -> None:
        self._writer = BackgroundThread(self._write_loop, name)
        self._writer.start()

    def _write_loop(self) -> None:
        """Each queued batch to ``_write`` until :data:`_STOP`; after a failure the rest is drained
        unwritten, so the simulation never blocks on the queue."""
        while True:
            batch = self._queue.get()
            if batch is _STOP:
                return
            if self.error is None:
                try:
                    self._write(batch)
                except Exception as exc:
                    self._fail(exc)
            self._written(batch)

    def _written(self, batch) -> None:
        """The writer is done with ``batch`` (a recorder that reuses its buffers takes them back)."""

    def _finish(self, blueprint) -> None:
        """At close, the last batch queued: stop the writer, flush every sink (bounded), disconnect
        (the file's footer), compact a file written in small chunks (:meth:`_compact`, with
        ``blueprint``), and say so when the recording is incomplete."""
        self._queue.put(_STOP)
        if self._writer is not None:
            self._writer.join()
        self._flush_stream(10.0)
        self.rec.disconnect()
        self._compact(blueprint)
        if self.error is not None:
            self._log.error("the %s is incomplete: %s", self.what, self.error)

    def _compact(self, blueprint) -> None:
        """At close, after the stream is disconnected: a file written footer-less in small chunks
        (a paced run's, a second's at a time) rewritten in large chunks with its index and
        ``blueprint`` (:func:`compact_rrd`), unless the recording failed or the file is over
        :data:`COMPACT_MAX_BYTES`; a compaction that fails keeps the file as written."""
        if self.error is not None or not self._compact_at_close:
            return
        size = self.path.stat().st_size
        if size > COMPACT_MAX_BYTES:
            self._log.info("%s %s left as written (%.0f MB in small chunks, streamed): compacting it would "
                           "read it whole into memory", self.what, self.path, size / 1e6)
            return
        try:
            compact_rrd(self.path, blueprint)
        except Exception:  # the file as written is complete and valid: keep it
            self._log.exception("compacting %s failed; keeping it as written", self.path)

    def _flush_stream(self, timeout_s: float) -> None:
        """Flush every sink. A viewer that does not keep up (or went away) is warned about once
        and costs at most ``timeout_s``; a sink that broke (the file: disk full) fails the recording."""
        try:
            self.rec.flush(timeout_sec=timeout_s)
        except Exception as exc:
            if "timed out" in str(exc) and (self.url or self.spawn):
                if not self._viewer_warned:
                    self._viewer_warned = True
                    self._log.warning("%s: the Rerun viewer is not keeping up or has gone away (%s); "
                                      "what it misses is buffered%s", self.what, _first_line(exc),
                                      "; the file is unaffected" if self.path is not None else "")
                return
            self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        """The recording broke (a write failed): say so in one line and stop the run, which asked for it."""
        if self.error is not None:
            return
        self.error = exc
        where = f" to {self.path}" if self.path is not None else ""
        self._log.error("%s%s failed: %s; stopping", self.what, where, _first_line(exc))
        if self._run is not None:
            self._run.stop(f"recording failed: {_first_line(exc)}")


class Recorder(StreamSinks, Participant):
    """Records (and/or streams live) the simulated flight in the layout of :mod:`sitl.runtime.recording.layout`.

    ``path``: the .rrd file (None: no file); ``spawn``: start a Rerun viewer and stream to it;
    ``connect``: stream to a running viewer at this address. At least one of them.
    """

    name = "recorder"
    role = Role.RECORDER

    def __init__(self, path: str | os.PathLike | None = None, *, spawn: bool = False,
                 connect: str | None = None, flush_interval_s: float = 1.0, lockstep_batch: int = 8192,
                 compact: bool = True, spawn_port: int = 9876, recording_name: str | None = None) -> None:
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        self._choose_sinks(path, spawn, connect, spawn_port)
        self.flush_interval_s = flush_interval_s
        self.lockstep_batch = max(1, int(lockstep_batch))
        self.compact = compact
        self.recording_name = recording_name
        self.vehicle = None
        self.batches = 0
        self.rows_written = 0
        self.write_cpu_s = 0.0
        """CPU time the writer thread spent converting and sending (for benchmarks)."""
        self._rows = np.zeros((0, _WIDTH))  # this batch's rows (see _record_row)
        self._count = 0            # rows in it (a Python airframe's; the compiled one counts its own)
        self._compiled = False     # the airframe's step writes the rows (model.kernel record_into)
        self._full_at = 0          # the vehicle's steps count at which the buffer is full
        self._spare: queue.SimpleQueue = queue.SimpleQueue()  # buffers the writer is done with
        self._texts: dict = {}
        self._targets: list = []
        self._new_waypoints: list = []       # received since the last flush: (time_ns, position m, label)
        self._pending_lock = threading.Lock()
        self._pending: list = []              # log_event from any thread: (source, text, level, time_ms|None)
        self._queue: queue.Queue = queue.Queue(maxsize=_QUEUE_BATCHES)
        self._active = None
        self._closed = False
        self._next_flush = 0.0
        self._batch_limit = self.lockstep_batch
        self._period_ns = 50 * _NS_PER_MS
        self._period_ms = 50
        self._clock_mask = 0
        self._trail_last = None
        self._held: dict[str, emit.OnChange] = {}  # the slow series' change filters, by entity
        self._last_stream_flush = 0.0
        self.frame: L.SceneFrame | None = None
        """What the 3D view is framed on: home, the take-off column and every waypoint received."""
        self._extent: np.ndarray | None = None   # (2, 3) m: lo and hi of those points
        self._reframe = False
        self._scale = 1.0  # the helicopter drawing's scale last sent

    # -- lifecycle ----------------------------------------------------------------
    def start(self, sim) -> None:
        self.vehicle = v = sim.vehicle
        sim.recorder = self
        self._period_ns = v.period_ms * _NS_PER_MS
        self._period_ms = v.period_ms
        lockstep = getattr(getattr(sim, "clock", None), "speedup", 0.0) == 0  # (an event-driven run has none)
        self._batch_limit = self.lockstep_batch if lockstep else 1 << 30
        self._clock_mask = 31 if lockstep else 0  # lockstep reads the wall clock every 32nd step only
        self._extent = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, v.takeoff_height_mm / 1e3]])
        self.frame = L.SceneFrame.around(self._extent)
        self._run = sim
        small_batches = not lockstep or self.lockstep_batch < _COMPACT_BELOW_ROWS
        self._compact_at_close = self.compact and self.path is not None and small_batches
        self.rec = rec = open_stream(self.path, self.spawn, self.spawn_port, self.url,
                                     lambda: L.blueprint(self.frame),
                                     footer=not self._compact_at_close)
        if self.recording_name:
            rec.send_recording_name(self.recording_name)
        L.log_static(rec, home=v.home)
        self._start_writer("recorder")
        self._next_flush = time.monotonic() + self.flush_interval_s
        self._text("vehicle", v.dsp_time_ms,
                   f"recording started: robot {v.robot_id}, {v.airframe.name or 'airframe'} model, "
                   f"period {v.period_ms} ms, {'lockstep' if lockstep else 'paced'}", "INFO")
        self._active, self._tuning, self._config = v.active, v.guidance, v.config
        self._rows = np.zeros((self._batch_limit if lockstep else _PACED_ROWS, _WIDTH))
        self._record_row(v)  # row 0 (a struct.error here: the airframe's tuples do not add up to the row)
        # (a second recorder of the same vehicle packs its rows in Python: the step writes one buffer)
        self._compiled = hasattr(v.airframe, "record_into") and not v.airframe.recording
        if self._compiled:  # from now on each step writes its row (the vehicle's part as set here)
            v.airframe.set_vehicle_row(self._rows[0, _VEHICLE])
            v.airframe.record_into(self._rows, 1)
            self._count = 0
        self._full_at = v.steps + len(self._rows) - 1

    def close(self, sim) -> None:
        if self._closed or self.rec is None:
            return
        self._closed = True
        v = self.vehicle
        reason = getattr(sim, "stop_reason", "") or _unwinding() or "done"
        self._text("vehicle", v.dsp_time_ms, f"recording finished ({reason})", "INFO")
        self._flush(final=True)
        if self._compiled:
            v.airframe.record_into(None)
        self._finish(L.blueprint(self.frame))

    # -- the step path ------------------------------------------------------------------
    def _record_row(self, v) -> None:
        # a Python airframe's step: what the vehicle says, packed into the batch's buffer (as _ROW)
        af = v.airframe
        wind_est = v.estimated_wind_mm_s
        queued, capacity, may_send, hover, flying, armed, health, failsafe = _vehicle_values(v)
        _ROW.pack_into(self._rows, self._count * _ROW.size, *af.outputs(), *af.estimated_outputs(), *af.inputs(),
                       *af.reference(), *v.wind_mm_s, *(wind_est if wind_est is not None else _NO_WIND), v.steps,
                       af.mode == "idle", queued, capacity, may_send, hover, flying, armed, af.saturated,
                       health, failsafe)
        self._count += 1

    def after_step(self, sim, events) -> None:
        v = self.vehicle
        if not self._compiled:
            self._record_row(v)
        if events:
            self._events(v, events)
            if self._compiled:
                self._vehicle_changed(v)
        if v.active is not self._active or v.guidance is not self._tuning or v.config is not self._config:
            self._target(v)
        if self._pending:
            self._take_pending(v)
        steps = v.steps
        if steps >= self._full_at:
            self._full()
        elif not steps & self._clock_mask and time.monotonic() >= self._next_flush:
            self._flush()

    def attention_step(self, sim) -> float:
        """Event-driven runs (:class:`~sitl.runtime.batch.BatchRun`): with the compiled airframe
        the steps write the rows, so the recorder runs on events and when its buffer is full;
        a Python airframe's rows are packed by :meth:`after_step`, so it runs after every step."""
        v = self.vehicle
        return self._full_at if self._compiled else v.steps + 1

    def _vehicle_changed(self, v) -> None:
        """The vehicle's part of the row (record_layout.VEHICLE) as it is now: in this step's row
        (the compiled step wrote what was set before) and in the rows the next steps write. Each
        change is an event (a retuned capacity: a new ``config``), so this runs after those only."""
        values = _vehicle_values(v)
        af = v.airframe
        af.set_vehicle_row(values)
        n = af.recorded_rows()
        if n:
            self._rows[n - 1, _VEHICLE] = values

    def _rows_now(self) -> int:
        """The rows of the current batch's buffer written so far."""
        return self.vehicle.airframe.recorded_rows() if self._compiled else self._count

    def _full(self) -> None:
        """The buffer is full: a lockstep batch is handed over, a paced one (flushed on time) grows."""
        if self._batch_limit == len(self._rows):
            self._flush()
            return
        n = self._rows_now()
        rows = np.zeros((2 * len(self._rows), _WIDTH))
        rows[:n] = self._rows[:n]
        self._rows = rows
        if self._compiled:
            self.vehicle.airframe.record_into(rows, n)
        self._full_at = self.vehicle.steps + len(rows) - n

    def _flush(self, final: bool = False) -> None:
        if self._pending:
            self._take_pending(self.vehicle)
        batch = _Batch(self._rows, self._rows_now(), self._texts, self._targets)
        batch.waypoints, self._new_waypoints = self._new_waypoints, []
        if self._reframe:
            self._reframe = False
            self.frame = batch.frame = L.SceneFrame.around(self._extent, margin=0.3)
        now = time.monotonic()
        batch.final = final
        batch.flush = final or now - self._last_stream_flush >= self.flush_interval_s * 0.5
        if batch.flush:
            self._last_stream_flush = now
        try:
            rows = self._spare.get_nowait()
        except queue.Empty:
            rows = np.zeros_like(self._rows)
        self._rows, self._count, self._texts, self._targets = rows, 0, {}, []
        if self._compiled:
            self.vehicle.airframe.record_into(rows)
        self._full_at = self.vehicle.steps + len(rows)
        self._next_flush = now + self.flush_interval_s
        if self._writer is not None and self._writer.is_alive():
            self._queue.put(batch)

    # -- events -------------------------------------------------------------------
    def _text(self, source: str, time_ms: int, text: str, level: str) -> None:
        self._texts.setdefault(source, []).append((time_ms * _NS_PER_MS, text, level))

    def _events(self, v, events) -> None:
        for e in events:
            text, level = describe_event(e)
            self._text("faults" if isinstance(e, _FAULT_EVENTS) else "vehicle", e.time_ms, text, level)
            if isinstance(e, ev.WaypointAccepted):
                wp = e.waypoint
                p = (wp.x_mm / 1e3, wp.y_mm / 1e3, wp.z_mm / 1e3)
                self._new_waypoints.append((e.time_ms * _NS_PER_MS, p, f"#{e.seq}"))
                if not self.frame.covers(p):
                    np.minimum(self._extent[0], p, out=self._extent[0])
                    np.maximum(self._extent[1], p, out=self._extent[1])
                    self._reframe = True

    def _target(self, v) -> None:
        """The active waypoint's tolerance box, with the tolerances the vehicle flies now."""
        wp = self._active = v.active
        g = self._tuning = v.guidance
        if v.config is not self._config:  # retuned: the buffer's capacity may be another
            self._config = v.config
            if self._compiled:
                self._vehicle_changed(v)
        t_ns = v.dsp_time_ms * _NS_PER_MS
        if wp is None:
            self._targets.append((t_ns, None))
            return
        hxy = (wp.acceptance_mm if wp.acceptance_mm is not None else g.tolerance_xy_mm) / 1e3
        self._targets.append((t_ns, (wp.x_mm / 1e3, wp.y_mm / 1e3, wp.z_mm / 1e3, hxy, hxy,
                                              g.tolerance_z_mm / 1e3, f"target #{wp.seq}")))

    def log_event(self, text: str, level: str = "INFO", source: str = "transport",
                  time_s: float | None = None) -> None:
        """Add a text event (a command, an ack, a mission event) to the recording.

        Thread-safe; cheap (an append under a lock). ``level`` is one of
        :data:`LEVELS` (WARNING is taken as WARN); ``source`` picks the entity
        ``/events/<source>``; ``time_s`` defaults to the current simulated time.
        """
        level = level.upper()
        level = "WARN" if level == "WARNING" else level
        if level not in LEVELS:
            level = "INFO"
        # stamped now (the vehicle's time is one int, read whole from any thread): an event-driven
        # recorder takes what is pending only when it next runs, maybe thousands of steps later
        v = self.vehicle
        time_ms = (None if v is None else v.dsp_time_ms) if time_s is None else int(round(time_s * 1000))
        with self._pending_lock:
            self._pending.append((source, str(text), level, time_ms))

    def log_error(self, code: int, detail: int = 0, *, source: str = "transport", context: str = "",
                  reason: str | None = None) -> None:
        """A DSP error report (code, detail) with its meaning, at level ERROR."""
        meaning = reason or describe(code)
        prefix = f"{context}: " if context else ""
        self.log_event(f"{prefix}DSP error {code} (detail {detail}): {meaning}", "ERROR", source)

    def _take_pending(self, v) -> None:
        with self._pending_lock:
            pending, self._pending = self._pending, []
        now_ms = v.dsp_time_ms
        for source, text, level, time_ms in pending:
            t = now_ms if time_ms is None else time_ms
            self._text(source, t, text, level)

    # -- the writer thread (StreamSinks._write_loop) ------------------------------------
    def _written(self, batch: _Batch) -> None:
        if len(batch.rows) == self._batch_limit:  # a lockstep batch's: reuse it
            self._spare.put(batch.rows)

    def _write(self, batch: _Batch) -> None:
        t0 = time.thread_time()
        rec = self.rec
        n = batch.count
        if n:
            # by column (contiguous), a copy: the buffer goes back to the step path while Rerun may
            # still hold what it was sent (the arrays below are views of this copy, sent as they are)
            c = np.ascontiguousarray(batch.rows[:n].T)
            steps = c[_STEP].astype(np.int64)
            time_ns = steps * self._period_ns
            idle = c[_IDLE] != 0
            idx = emit.time_indexes(time_ns)
            emit.send_scalars(rec, L.INPUTS, idx, c[_INP].T)
            phys = _to_physical(c[_OUT])  # (13, n), in place
            emit.send_outputs(rec, idx, phys)
            position = phys[0:3].T
            ref = c[_REF]
            ref_pos = ref[0:3].T / 1e3
            every = steps % L.ERROR_EVERY_STEPS == 0
            errors_idx = emit.time_indexes(time_ns[every])
            err = _distances(position[every] - ref_pos[every])
            err[idle[every]] = np.nan
            emit.send_scalars(rec, L.TRACKING_ERROR, errors_idx, err)
            est = _to_physical(c[_EST])
            est_position = est[0:3].T
            emit.send_scalars(rec, L.ESTIMATE_POSITION, idx, est_position)
            detail = steps % L.ESTIMATE_EVERY_STEPS == 0
            detail_idx = emit.time_indexes(time_ns[detail])
            emit.send_scalars(rec, L.ESTIMATE_VELOCITY, detail_idx, est[3:6, detail].T)
            emit.send_scalars(rec, L.ESTIMATE_ATTITUDE, detail_idx, est[6:9, detail].T)
            emit.send_scalars(rec, L.ESTIMATE_ERROR, errors_idx, _distances(est_position[every] - position[every]))
            wind = c[_WIND].T / 1e3
            slow = {  # the held series: sent on change only (emit.OnChange)
                L.REFERENCE_POSITION: ref_pos,
                L.REFERENCE_VELOCITY: ref[3:6].T / 1e3,
                L.REFERENCE_YAW: ref[8] * RAD_PER_STEP,
                L.STATUS_FLAGS: c[_FLAGS].T,
                L.STATUS_BUFFER: c[_BUFFER].T,
                L.STATUS_HEALTH: c[_HEALTH].T,
                L.WIND_TRUE: wind,
            }
            for path in L.HELD_PATHS:
                values = slow[path]
                keep = self._held.setdefault(path, emit.OnChange(L.HELD_REFRESH_STEPS)).keep(values, batch.final)
                emit.send_scalars(rec, path, emit.time_indexes(time_ns[keep]), values[keep])
            drawn = steps % L.WIND_EVERY_STEPS == 0
            if drawn.any():
                wind_est = c[_WIND_EST, drawn].T / 1e3
                sub = emit.time_indexes(time_ns[drawn])
                emit.send_scalars(rec, L.WIND_ESTIMATED, sub, wind_est)
                emit.send_points(rec, L.ESTIMATE, sub, est_position[drawn])
                emit.send_arrows(rec, L.WIND, sub, position[drawn], wind[drawn])
                emit.send_arrows(rec, L.WIND_ESTIMATE, sub, est_position[drawn], wind_est)
            emit.send_poses(rec, idx, position, phys[6], phys[7], phys[8])
            self._trail_last = emit.send_trail(rec, time_ns, position, self._trail_last)
        if batch.waypoints:
            t_ns, positions, labels = zip(*batch.waypoints)
            emit.send_waypoints(rec, t_ns, np.asarray(positions), labels)
        if batch.frame is not None:
            rec.send_blueprint(L.blueprint(batch.frame), make_active=True, make_default=True)
            scale = L.helicopter_scale(batch.frame)
            if scale != self._scale:
                self._scale = scale
                last = int(steps[-1]) if n else self.vehicle.steps
                emit.send_helicopter_scale(rec, last * self._period_ns, scale)
        if batch.targets:
            emit.send_targets(rec, [t[0] for t in batch.targets], [t[1] for t in batch.targets])
        for source, texts in batch.texts.items():
            emit.send_text(rec, L.event_path(source), [t[0] for t in texts], [t[1] for t in texts],
                           [t[2] for t in texts])
        self.batches += 1
        self.rows_written += n
        if batch.flush:
            self._flush_stream(_VIEWER_FLUSH_S if (self.url or self.spawn) else 5.0)
        self.write_cpu_s += time.thread_time() - t0


_VIEWER_FLUSH_S = 0.25
"""How long a flush waits for a viewer link before going on (the file is flushed regardless)."""
_PROBE_S = 0.5
"""How long ``--rerun-connect`` waits for the viewer's port to answer at start."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _check_display() -> None:
    """A spawned viewer opens a window: refuse at once where there is no display to open it on."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UserError("--rerun: no display to open a viewer window on (DISPLAY and WAYLAND_DISPLAY are "
                        "unset); use --record FILE.rrd, or --rerun-connect HOST:PORT to a viewer elsewhere")


def _check_listening(url: str) -> None:
    """Refuse at once (within :data:`_PROBE_S`) when nothing listens at the viewer's address."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "http://", 1))
    host, port = parts.hostname or "127.0.0.1", parts.port or (443 if parts.scheme == "https" else 80)
    try:
        with socket.create_connection((host, port), timeout=_PROBE_S):
            pass
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc)).lower()
        raise UserError(f"--rerun-connect {host}:{port}: no Rerun viewer answers there ({reason}); "
                        f"start one first (rerun) or leave the option out") from None


def _unwinding() -> str:
    """What is ending the run when :meth:`Recorder.close` runs while an exception unwinds it."""
    exc = sys.exc_info()[1]
    if exc is None:
        return ""
    return str(exc) if isinstance(exc, KeyboardInterrupt) and str(exc) else f"{type(exc).__name__}: {exc}"


def _vehicle_values(v) -> tuple:
    """The vehicle's part of a row, in :data:`model.kernel.record_layout.VEHICLE` order."""
    return (v.queued, v.config.buffer_capacity, v.may_send, v.hover, v.phase in _FLYING, v.armed,
            v.health_bits, v.failsafe)


def _distances(d: np.ndarray) -> np.ndarray:
    """(N, 3) [3D, horizontal, vertical] lengths of the (N, 3) differences ``d``."""
    return np.stack([np.sqrt((d * d).sum(axis=1)), np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])], axis=1)


def _to_physical(outputs: np.ndarray) -> np.ndarray:
    """(13, N) outputs by column in mm, mm/s, steps, steps/s, rpm -> m, m/s, rad, rad/s, rpm (in place)."""
    outputs[0:6] /= 1e3
    outputs[6:12] *= RAD_PER_STEP
    return outputs


def open_stream(path, spawn: bool, spawn_port: int, url: str | None, blueprint: Callable[[], object],
                footer: bool = True):
    """A new recording stream sending to the file ``path`` (None: none), a viewer spawned on
    ``spawn_port`` and/or the viewer at ``url``, with ``blueprint()`` as its default layout.
    ``footer``: end the file with its chunk index (held in memory until then; leave it out of a
    file that is compacted when closed).

    A recorder calls it before anything else of Rerun's: the SDK's first import starts its runtime
    threads, and these and the stream's own are started here under
    :func:`~sitl.runtime.participant.threads_leave_signals_to_main`.

    A sink Rerun refuses (an address, a path) is the user's input: :class:`UserError`.
    """
    with threads_leave_signals_to_main():
        import rerun as rr

        layout = blueprint()
        rec = rr.RecordingStream(L.APPLICATION_ID, recording_id=uuid.uuid4())
        sinks = []
        if spawn:
            rec.spawn(port=spawn_port, connect=False)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{spawn_port}/proxy"))
        if url:
            sinks.append(rr.GrpcSink(url))
        if path is not None:
            sinks.append(rr.FileSink(str(path), write_footer=footer))
        try:
            rec.set_sinks(*sinks, default_blueprint=layout)
        except Exception as exc:
            raise UserError(f"recording: {exc}") from None
    return rec


def describe_event(e) -> tuple[str, str]:
    """A line of text and a level (one of :data:`LEVELS`) for a vehicle event, as the recording logs it."""
    if isinstance(e, ev.WaypointAccepted):
        wp = e.waypoint
        heading = "keep" if wp.heading_steps is None else f"{wp.heading_steps * RAD_PER_STEP:+.3f} rad"
        speed = "port" if wp.speed_mm_s is None else f"{wp.speed_mm_s / 1e3:g} m/s"
        extra = f", hold {wp.hold_s:g} s" if wp.hold_s else ""
        extra += f", acceptance {wp.acceptance_mm / 1e3:g} m" if wp.acceptance_mm is not None else ""
        extra += f", tag {wp.tag}" if wp.tag is not None else ""
        return (f"waypoint #{e.seq} accepted: x {wp.x_mm / 1e3:.3f} y {wp.y_mm / 1e3:.3f} "
                f"z {wp.z_mm / 1e3:.3f} m, heading {heading}, speed {speed}{extra}", "INFO")
    if isinstance(e, ev.WaypointStarted):
        return f"waypoint #{e.seq} started", "INFO"
    if isinstance(e, ev.WaypointReached):
        return f"waypoint #{e.seq} reached", "INFO"
    if isinstance(e, ev.WaypointsCleared):
        return f"{e.count} waypoint(s) cleared", "WARN"
    if isinstance(e, ev.PhaseChanged):
        return f"mode {e.old} -> {e.new}", "INFO"
    if isinstance(e, ev.HoverChanged):
        return ("hover: holding position" if e.hover else "resume: flying the waypoints"), "INFO"
    if isinstance(e, ev.FlowControlChanged):
        return ("flow control: buffer has room (may send)" if e.may_send
                else "flow control: buffer full (stop sending)"), "DEBUG"
    if isinstance(e, ev.ArmingChanged):
        return ("armed" if e.armed else "disarmed"), "INFO"
    if isinstance(e, ev.ErrorInjected):
        return f"DSP error {e.code} (detail {e.detail}): {describe(e.code)}", "ERROR"
    if isinstance(e, ev.FaultChanged):
        name = e.name.replace("_", " ")
        return (f"fault: {name} (health bit {e.bit})", "ERROR") if e.active else (f"fault cleared: {name}", "INFO")
    if isinstance(e, ev.FailsafeEngaged):
        return f"failsafe {e.name} (stage {e.action}): {e.cause}", "CRITICAL"
    if isinstance(e, ev.FailsafeEnded):
        return f"failsafe {e.name} ended: {e.cause} gone", "WARN"
    if isinstance(e, ev.Crashed):
        return f"crashed: {e.cause}; motors off, commands refused", "CRITICAL"
    if isinstance(e, (ev.WindChanged, ev.Retuned)):
        return e.text, "INFO"
    if isinstance(e, ev.SpeedClamped):
        return (f"speed {e.requested_mm_s / 1e3:g} m/s above the envelope: flying {e.flown_mm_s / 1e3:g} m/s",
                "WARN")
    if isinstance(e, Collision):
        return e.describe(), "ERROR"
    if isinstance(e, NearMiss):
        return e.describe(), "WARN"
    return repr(e), "INFO"


def compact_rrd(path: str | os.PathLike, blueprint=None) -> None:
    """Rewrite a finished recording in large chunks (atomically), with ``blueprint`` as its
    default layout (None: the single vehicle's, :func:`~sitl.runtime.recording.layout.blueprint`)."""
    import rerun as rr
    from rerun.chunk import RrdReader

    path = Path(path)
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a paced file has no footer by design: it is streamed
        reader = RrdReader(path)
        entry = reader.recordings()[0]
        store = reader.stream().collect()
    tmp = path.with_name(path.name + ".compacting")
    rec = rr.RecordingStream(entry.application_id, recording_id=entry.recording_id, send_properties=False)
    try:
        rec.save(str(tmp), default_blueprint=blueprint if blueprint is not None else L.blueprint())
        rec.send_chunks(store)
        rec.flush(timeout_sec=60.0)
    finally:
        rec.disconnect()
    os.replace(tmp, path)
    log.info("compacted %s in %.2f s", path, time.monotonic() - t0)
