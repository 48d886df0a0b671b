"""The ``dsp`` transport: PCComm over a serial device or a pseudo-terminal.

``sitl --transport dsp --port PATH`` (``--baud N``, default 115200) opens a
serial device with pyserial; ``--port pty`` creates a pseudo-terminal and
prints the path a Bridge Module should open (one line on standard output:
``DSP pseudo-terminal: /dev/pts/N``).

Threads and queues (nothing is shared without one or the other):

* the **reader** thread reads the port in chunks
  (``read(max(1, in_waiting))``, 50 ms timeout, 10 ms while a frame is
  half-read: :func:`~protocol.dsp.serial_port.read_chunk`), decodes them with its own
  :class:`~protocol.dsp.Receiver`, stamped with wall time, and puts the
  decoded frames on the inbox queue, then asks the simulation
  (:meth:`Host.call_soon <sitl.runtime.participant.Host.call_soon>`) to
  service the link. A read that returns nothing polls the receiver, which
  applies the spec's inter-byte timeout: a frame whose bytes stopped coming
  50 ms ago is abandoned with error 3 within about 10 ms more, and the good
  frames it had swallowed are executed. The reader never dies of what it
  reads: an exception from the receiver is logged, counted
  (:attr:`TransportStats.receiver_failures`) and the receiver is reset;
* the **simulation** thread executes the frames (:class:`~protocol.dsp.session.DspSession`:
  vehicle calls, acks, errors, flow control) -- as soon as they arrive when
  the clock is paced, between two steps without stepping the physics, and in
  any case before the next step -- and after each step sends flow control
  and the state message; it encodes the outgoing frames and puts them on the
  outbox, which never blocks;
* the **writer** thread writes the outbox to the port. When it falls behind
  (a real 115200-baud line cannot carry the full state stream at a high
  speed-up), state frames are dropped first, oldest first, and counted;
  acks, errors and flow control are never dropped. On a pseudo-terminal
  nobody reads, written bytes are discarded after a stall, as a serial line
  with nothing attached loses them, so a Bridge that closes and reopens the
  device does not stall the simulator.

The port stays open whatever the Bridge does: on a pseudo-terminal the
transport holds the slave end itself, and a serial device that fails (a USB
adapter unplugged) is reopened every second until it is back. An outage is
reported when it changes, not on every retry: one warning when the port
starts failing (why, and whether the first reopen failed too), one more only
if the reason changes, and one line when it is back (after how long and how
many attempts); the recording gets the same lines.

Wall time: the reader stamps bytes with ``time.monotonic()`` of its own IO
thread (:func:`~protocol.dsp.serial_port.read_chunk`). The inter-byte timeout is a property of the line (the spec: wall
time, not scaled by the speed-up), so it reads the clock the bytes really
arrive by; the sans-IO receiver takes that time as an argument and is tested
with any clock.
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

from sitl.core.events import Event
from sitl.runtime.participant import BackgroundThread, Host, Participant, UserError

from . import messages as m
from .encoder import encode
from .serial_port import DEFAULT_BAUD, READ_TIMEOUT_S, PtyPort, open_serial, read_chunk, write_all
from .receiver import Direction, FrameError, Receiver
from .session import DspSession

__all__ = ["DspTransport", "Outbox", "TransportStats", "PortOutage", "make_transport", "announce_stdout"]

log = logging.getLogger("sitl.dsp")

REOPEN_INTERVAL_S = 1.0
"""A failed serial device is reopened this often."""
DROP_LOG_INTERVAL_S = 10.0
"""State-frame drops are reported at most this often (wall seconds)."""
FAILURE_LOG_INTERVAL_S = 10.0
"""Receiver failures after the first are summarised at most this often (wall seconds)."""
LINE_BACKLOG_S = 0.1
"""On a serial device, at most this much line time of state frames waits for the writer."""
STATE_FRAME_BYTES = 75
"""A state frame with every group."""
PTY_QUEUED_STATES = 1024
"""State frames that may wait for the writer on a pseudo-terminal."""


def announce_stdout(path: str) -> None:
    """Print the pseudo-terminal's path on standard output, one line, flushed."""
    print(f"DSP pseudo-terminal: {path}", file=sys.stdout, flush=True)


@dataclass
class TransportStats:
    """Counters of a link (read from any thread; each is written by one thread only)."""

    bytes_in: int = 0
    frames_in: int = 0
    bytes_out: int = 0
    frames_out: int = 0
    states_dropped: int = 0
    """State frames dropped because the writer fell behind."""
    bytes_discarded: int = 0
    """Bytes written that nobody read (pseudo-terminal) or the device refused."""
    frames_timed_out: int = 0
    """Frames abandoned by the inter-byte timeout (answered with error 3)."""
    receiver_failures: int = 0
    """Exceptions the receiver raised (a bug): each logged, its bytes dropped, reading goes on."""
    port_outages: int = 0
    """Times the port failed (a device unplugged); each outage is logged once, and its end."""
    reopen_attempts: int = 0
    """Attempts to reopen a failed serial device."""


class PortOutage:
    """Reports a failing port when its condition changes, never once per retry.

    :meth:`failed` logs a warning when the port starts failing or the reason
    changes; :meth:`recovered` logs one line when it is back (after how long,
    how many attempts). ``event_log`` (if given) gets the same lines, for
    the recording.
    """

    def __init__(self, what: str, stats: TransportStats,
                 event_log: Callable[[str, str], None] | None = None) -> None:
        self.what = what
        self.stats = stats
        self.event_log = event_log
        self.reason: str | None = None
        """Why the port is failing now; None while it works."""
        self._since = 0.0

    @property
    def failing(self) -> bool:
        return self.reason is not None

    def failed(self, reason: str, context: str = "") -> None:
        """The port fails because of ``reason``; reported if new or changed (``context`` leads the line)."""
        if reason == self.reason:
            return
        if self.reason is None:
            self.stats.port_outages += 1
            self._since = time.monotonic()
        self.reason = reason
        self._report(logging.WARNING, f"{self.what}: {context}{reason}")

    def recovered(self, how: str = "works again") -> None:
        if self.reason is None:
            return
        self.reason = None
        self._report(logging.INFO, f"{self.what} {how} after {time.monotonic() - self._since:.1f} s "
                                   f"({self.stats.reopen_attempts} reopen attempts so far)")

    def _report(self, level: int, text: str) -> None:
        log.log(level, "%s", text)
        if self.event_log is not None:
            self.event_log(text, "WARN" if level >= logging.WARNING else "INFO")


class Outbox:
    """Encoded frames waiting for the writer; never blocks the producer.

    At most ``max_states`` state frames wait: a new one beyond that drops the
    oldest waiting state frame. Other frames are never dropped. Frames leave
    in the order they were put.
    """

    def __init__(self, max_states: int = 32) -> None:
        if max_states < 1:
            raise ValueError(f"max_states must be >= 1, got {max_states!r}")
        self.max_states = max_states
        self.dropped_states = 0
        self._frames: deque[tuple[bytes, bool]] = deque()
        self._states = 0
        self._closed = False
        self._cond = threading.Condition(threading.Lock())

    def put(self, frame: bytes, is_state: bool = False) -> None:
        with self._cond:
            if is_state:
                if self._states >= self.max_states:
                    self._drop_oldest_state()
                self._states += 1
            self._frames.append((frame, is_state))
            self._cond.notify()

    def _drop_oldest_state(self) -> None:
        for i, (_, is_state) in enumerate(self._frames):
            if is_state:
                del self._frames[i]
                self._states -= 1
                self.dropped_states += 1
                return

    def take(self, timeout: float | None = None) -> bytes | None:
        """Everything waiting, joined (waits up to ``timeout`` for something); None once closed and empty."""
        with self._cond:
            if not self._frames and not self._closed:
                self._cond.wait(timeout)
            if not self._frames:
                return None if self._closed else b""
            data = b"".join(frame for frame, _ in self._frames)
            self._frames.clear()
            self._states = 0
            return data

    def close(self) -> None:
        """No more frames will come; :meth:`take` returns what is left, then None."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._frames)


class DspTransport(Participant):
    """The DSP end of a PCComm link, as a simulation participant.

    Parameters
    ----------
    port
        A serial device path, or ``"pty"`` to create a pseudo-terminal.
    baud
        Baud rate of a serial device (a pseudo-terminal has none).
    announce
        Called with the pseudo-terminal's path once it exists (default: print
        it on standard output); None to stay silent.
    max_queued_states
        State frames that may wait for the writer before the oldest is
        dropped. Default: on a serial device, about 0.1 s of line time at
        ``baud`` (so acks behind them wait no longer than that); on a
        pseudo-terminal, which has no line rate, 1024 (bursts of steps after
        a stall must not lose state frames).
    stall_s
        Wall seconds the writer waits for room on the port before it treats
        the other side as absent and discards what was not read.
    reopen_interval_s
        Wall seconds between two attempts to reopen a failed serial device.
    """

    name = "dsp transport"

    def __init__(self, port: str = "pty", *, baud: int = DEFAULT_BAUD,
                 announce: Callable[[str], None] | None = announce_stdout,
                 max_queued_states: int | None = None, stall_s: float = 0.5,
                 reopen_interval_s: float = REOPEN_INTERVAL_S) -> None:
        if not reopen_interval_s > 0:
            raise ValueError(f"reopen_interval_s must be > 0, got {reopen_interval_s!r}")
        self.port_spec = port
        self.baud = baud
        self.announce = announce
        self.stall_s = stall_s
        self.reopen_interval_s = reopen_interval_s
        self.stats = TransportStats()
        self.outage = PortOutage(f"serial port {port}" if port != "pty" else "the DSP pseudo-terminal",
                                 self.stats, self._record)
        self.session: DspSession | None = None
        self._port = None
        self._port_lock = threading.Lock()  # the writer vs the reader reopening a failed device
        if max_queued_states is None:
            max_queued_states = PTY_QUEUED_STATES if port == "pty" else max(
                4, int(baud / 10 * LINE_BACKLOG_S / STATE_FRAME_BYTES))
        self._outbox = Outbox(max_queued_states)
        self._inbox: queue.SimpleQueue[list] = queue.SimpleQueue()
        self._service_pending = threading.Event()
        self._stop = threading.Event()
        self._sim: Host | None = None
        self._threads: list[threading.Thread] = []
        self._next_drop_log = 0.0
        self._drops_logged = 0
        self._next_failure_log = 0.0
        self._failures_logged = 0

    # -- the port -------------------------------------------------------------------------
    @property
    def is_pty(self) -> bool:
        return self.port_spec == "pty"

    @property
    def path(self) -> str | None:
        """The device path the Bridge opens (the pseudo-terminal's slave), once open."""
        port = self._port
        return None if port is None else (port.path if self.is_pty else self.port_spec)

    def open(self) -> None:
        """Open the port now (idempotent); :meth:`start` does it if not done.

        Raises :class:`~sitl.runtime.participant.UserError` if the device cannot be opened.
        """
        if self._port is not None:
            return
        if self.is_pty:
            self._port = PtyPort(timeout=READ_TIMEOUT_S)
            log.info("DSP pseudo-terminal: %s (a Bridge Module opens this path)", self._port.path)
            if self.announce is not None:
                self.announce(self._port.path)
        else:
            self._port = open_serial(self.port_spec, self.baud, timeout=READ_TIMEOUT_S)
            log.info("DSP serial port %s open at %d baud", self.port_spec, self.baud)

    # -- participant ------------------------------------------------------------------------
    def start(self, sim: Host) -> None:
        self.open()
        self._sim = sim
        self.session = DspSession(sim.vehicle)
        self.session.start()
        self._flush()
        self._threads = [BackgroundThread(self._read_loop, "dsp-reader"),
                         BackgroundThread(self._write_loop, "dsp-writer")]
        for t in self._threads:
            t.start()

    def before_step(self, sim: Host) -> None:
        self._service()

    def after_step(self, sim: Host, events: list[Event]) -> None:
        self.session.after_step(events)
        self._flush()

    def close(self, sim: Host | None = None) -> None:
        self._stop.set()
        _cancel_read(self._port)  # the reader stops now, not at the end of its read's timeout
        reader = self._threads[0] if self._threads else None
        if reader is not None:
            reader.join(timeout=2.0)
        if self.session is not None:
            self._service()  # answer what arrived during the last step
        self._outbox.close()
        if len(self._threads) > 1:
            self._threads[1].join(timeout=2.0)
        with self._port_lock:
            port, self._port = self._port, None
            if port is not None:
                port.close()
        s = self.stats
        s.states_dropped = self._outbox.dropped_states
        log.info("DSP link closed: %d frames (%d bytes) in, %d frames (%d bytes) out, "
                 "%d state frames dropped, %d bytes discarded",
                 s.frames_in, s.bytes_in, s.frames_out, s.bytes_out, s.states_dropped, s.bytes_discarded)

    # -- simulation thread ----------------------------------------------------------------------
    def _service_call(self, _vehicle) -> None:
        self._service_pending.clear()
        self._service()

    def _service(self) -> None:
        """Execute every frame the reader has decoded, then hand the answers to the writer."""
        session = self.session
        recorder = self._sim.recorder if self._sim is not None else None
        while True:
            try:
                frames = self._inbox.get_nowait()
            except queue.Empty:
                break
            if recorder is not None:
                for frame in frames:
                    recorder.log_event(f"from Bridge: {frame}", "WARN" if isinstance(frame, FrameError)
                                       else "INFO", source="dsp")
            session.receive_all(frames)
        self._flush()

    def _flush(self) -> None:
        outbox = self._outbox
        recorder = self._sim.recorder if self._sim is not None else None
        for message in self.session.take_outgoing():
            if recorder is not None and type(message) is not m.StateReport:
                if type(message) is m.ErrorReport:
                    recorder.log_error(message.code, message.detail, source="dsp", context="sent to the Bridge")
                else:
                    recorder.log_event(f"to Bridge: {message}", source="dsp")
            try:
                frame = encode(message)
            except (ValueError, TypeError):  # a bug, not the Bridge's fault: report, keep flying
                log.exception("cannot encode %r; not sent", message)
                continue
            outbox.put(frame, type(message) is m.StateReport)
            self.stats.frames_out += 1
        if outbox.dropped_states > self._drops_logged:
            now = time.monotonic()
            if now >= self._next_drop_log:
                self._next_drop_log = now + DROP_LOG_INTERVAL_S
                log.warning("the link is slower than the state stream: %d state frames dropped so far "
                            "(lower --speedup or the state mask, or raise --baud)", outbox.dropped_states)
                self._drops_logged = outbox.dropped_states

    # -- reader thread -----------------------------------------------------------------------------
    def _read_loop(self) -> None:
        receiver = Receiver(Direction.PC_TO_DSP)
        stats = self.stats
        while not self._stop.is_set():
            port = self._port
            if port is None:
                return
            try:
                # bytes arrived by now; none: the line was quiet until now
                data, now = read_chunk(port, receiver.pending_bytes > 0)
            except Exception as exc:  # a device unplugged, an fd gone: keep the simulator flying
                if self._stop.is_set():
                    return
                self._port_failed(exc)
                continue
            if self.outage.failing and self.is_pty:
                self.outage.recovered()
            try:
                if data:
                    stats.bytes_in += len(data)
                    frames = receiver.feed(data, now)
                else:
                    frames = receiver.poll(now)
            except Exception:  # a bug in decoding: the link must not go deaf because of it
                self._receiver_failed(receiver, len(data))
                continue
            if frames:
                stats.frames_in += len(frames)
                stats.frames_timed_out += sum(1 for f in frames if type(f) is FrameError and f.timed_out)
                self._inbox.put(frames)
                if not self._service_pending.is_set():
                    self._service_pending.set()
                    self._sim.call_soon(self._service_call)

    def _receiver_failed(self, receiver: Receiver, n_bytes: int) -> None:
        """Log (the first with its traceback, then a summary at most every 10 s), count, reset."""
        self.stats.receiver_failures += 1
        held = receiver.pending_bytes
        receiver.reset()
        if self._failures_logged == 0:
            log.exception("the DSP receiver failed on %d bytes (a bug); %d held bytes dropped, reading goes on",
                          n_bytes, held)
        else:
            now = time.monotonic()
            if now < self._next_failure_log:
                return
            log.error("the DSP receiver has failed %d times so far (a bug); reading goes on",
                      self.stats.receiver_failures)
        self._failures_logged = self.stats.receiver_failures
        self._next_failure_log = time.monotonic() + FAILURE_LOG_INTERVAL_S
        self._record(f"DSP receiver failure (a bug), {self.stats.receiver_failures} so far", "ERROR")

    def _record(self, text: str, level: str) -> None:
        """A line into the recording, if one is running (thread-safe)."""
        recorder = self._sim.recorder if self._sim is not None else None
        if recorder is not None:
            recorder.log_event(text, level, source="dsp")

    def _port_failed(self, exc: Exception) -> None:
        if self.is_pty:  # our own pseudo-terminal cannot go away; do not spin if it somehow did
            self.outage.failed(f"reading failed ({exc}); retrying every {self.reopen_interval_s:g} s")
            self._stop.wait(self.reopen_interval_s)
            return
        retry = f"; retrying every {self.reopen_interval_s:g} s"
        with self._port_lock:
            port, self._port = self._port, _ClosedPort()
        try:
            port.close()
        except Exception:
            pass
        # One report of the outage: the failure and the first reopen together.
        new, why = self._try_reopen()
        if new is not None:
            self.stats.port_outages += 1
            log.warning("serial port %s failed (%s); reopened at once", self.port_spec, exc)
            self._install(new)
            return
        self.outage.failed(f"cannot be reopened ({why}){retry}", context=f"failed ({exc}) and ")
        while not self._stop.wait(self.reopen_interval_s):
            new, why = self._try_reopen()
            if new is None:
                self.outage.failed(f"cannot be reopened ({why}){retry}")  # logged only if the reason changed
                continue
            if self._install(new):
                self.outage.recovered("reopened")
            return

    def _try_reopen(self):
        """``(port, None)``, or ``(None, why it cannot be opened)``."""
        self.stats.reopen_attempts += 1
        if not os.path.exists(self.port_spec):
            return None, "no such device"
        try:
            return open_serial(self.port_spec, self.baud), None
        except UserError as exc:
            return None, str(exc).removeprefix(f"cannot open serial port {self.port_spec!r}: ")
        except Exception as exc:
            return None, str(exc) or type(exc).__name__

    def _install(self, new) -> bool:
        """Use the reopened ``new`` port; False (and close it) if the transport is stopping."""
        with self._port_lock:
            if self._stop.is_set():
                new.close()
                return False
            self._port = new
        return True

    # -- writer thread ------------------------------------------------------------------------------
    def _write_loop(self) -> None:
        stats = self.stats
        outbox = self._outbox
        complained = False
        while True:
            data = outbox.take(timeout=1.0)
            if data is None:
                return
            if not data:
                continue
            with self._port_lock:
                port = self._port
                if port is None or isinstance(port, _ClosedPort):
                    stats.bytes_discarded += len(data)
                    continue
                try:
                    written, stalled = write_all(port.fd, data, self.stall_s)
                    if stalled and self.is_pty:
                        # Nobody is reading: drop what is pending on the line, then carry on.
                        stats.bytes_discarded += port.discard_unread()
                        more, stalled = write_all(port.fd, data[written:], self.stall_s)
                        written += more
                        if not complained:
                            complained = True
                            log.info("nobody is reading %s: output is discarded until a Bridge reads it",
                                     port.path)
                    elif not stalled:
                        complained = False
                except OSError as exc:
                    written, stalled = 0, True
                    log.warning("writing to %s failed: %s", self.path, exc)
            stats.bytes_out += written
            if stalled:
                stats.bytes_discarded += len(data) - written
            stats.states_dropped = outbox.dropped_states


def _cancel_read(port) -> None:
    """Wake a read of ``port`` waiting in another thread, if the port can (pyserial on POSIX, PtyPort)."""
    cancel = getattr(port, "cancel_read", None)
    if cancel is not None:
        try:
            cancel()
        except Exception:  # a port that failed: its reader is not waiting in it
            pass


class _ClosedPort:
    """Stands in for a serial device being reopened: reads wait, writes are discarded."""

    in_waiting = 0
    fd = -1
    name = "(reopening)"

    def read(self, size: int = 1) -> bytes:
        time.sleep(READ_TIMEOUT_S)
        return b""

    def close(self) -> None:
        pass


def make_transport(settings, announce: Callable[[str], None] | None = announce_stdout) -> DspTransport:
    """The transport ``sitl --transport dsp`` runs: ``settings.port`` at ``settings.baud``.

    ``settings`` is the ``[serial]`` section (:class:`sitl.runtime.config.SerialSettings`).

    The port is opened here, before the simulation starts, so a path that
    cannot be opened is a one-line error (exit status 2) and a
    pseudo-terminal's path is told at once (``announce``: printed on
    standard output by default; a fleet names the robot in it).
    """
    transport = DspTransport(settings.port, baud=settings.baud, announce=announce)
    transport.open()
    return transport
