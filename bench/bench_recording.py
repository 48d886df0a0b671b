"""Recording overhead and file size (issue 5's benchmark). Prints numbers; no pass/fail.

    OPENBLAS_NUM_THREADS=1 python bench/bench_recording.py [--minutes 30] [--paced-seconds 15]

1. Lockstep: the same mission (take off, then laps of a 30 m circle through the
   waypoint buffer) flown for ``--minutes`` simulated minutes without and with
   the recorder writing an .rrd; wall and CPU time per control step (best of
   ``--repeat``), and the recorder's own cost per step: its step path in the
   main thread (``after_step``) plus its writer thread's CPU per row, against
   the step without the recorder (the budget), and the whole process's CPU
   (every thread, Rerun's encoder and file writer included; what is left of it
   beyond the recorder's own is printed as Rerun's threads'). The per-step
   loop (:class:`~sitl.runtime.simulation.Simulation`), as ``sitl`` runs a
   lockstep simulation with transports. Then Rerun's floor: the run's ``send_columns``
   calls captured and made again on a fresh stream to a file, their columns
   ready -- what the SDK alone spends on this recording (send path, encoding,
   compression, file, footer), whatever a recorder does before it.
1b. The same mission event-driven (:class:`~sitl.runtime.batch.BatchRun`, as
   ``sitl-tools fly`` flies): Python runs only on events, the compiled airframe
   writes the recorder's rows; wall and CPU per step without and with the
   recorder, and the recorder's own CPU (its main-thread time, start and close
   included, plus the writer thread's).
2. Speed-up 1: ``--paced-seconds`` of real time without and with the recorder;
   the step path (from the first participant's before_step to the end of the
   last after_step) per step, mean / p99 / max, and missed deadlines.
3. File size per simulated hour, extrapolated linearly from the lockstep
   recording (and from the paced one, before and after the compaction at close).
4. Memory over ``--hours`` simulated hours (0: skipped) flown in lockstep, without and with
   the recorder, and with the recorder in one-second batches as a paced run
   writes them (footer-less, compacted at close), each in a fresh process: the
   RSS at the start, the middle and the end, and its growth per hour after the
   first; then ``sitl-tools plot`` of the lockstep recording: the plot
   process's own peak RSS (``wait4``) and wall time.
5. The budgets (issue 14) beside the numbers measured, and the share of the
   recording budget Rerun's floor takes on its own.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from model.units import Home
from sitl.runtime.clock import make_clock
from sitl.runtime.config import load_config
from sitl.runtime.participant import Participant
from sitl.runtime.simulation import Simulation, build_vehicle
from sitl.core.vehicle import Waypoint


class Laps(Participant):
    """Take off, then keep the buffer fed with points of a circle (radius 30 m, 3 m/s)."""

    name = "laps"

    def __init__(self, radius_mm=30000.0, points=24, speed_mm_s=3000.0):
        self.k = 0
        self.radius, self.points, self.speed = radius_mm, points, speed_mm_s

    def start(self, sim):
        sim.vehicle.take_off()

    def before_step(self, sim):
        v = sim.vehicle
        if v.flying and v.may_send and v.queued < 2:
            a = 2 * math.pi * self.k / self.points
            self.k += 1
            v.push_waypoint(Waypoint(self.radius * math.cos(a) - self.radius, self.radius * math.sin(a), 10000.0,
                                     None, speed_mm_s=self.speed))

    def attention_step(self, sim):  # it acts only when before_step would (every event runs it too)
        v = sim.vehicle
        return v.steps + 1 if v.flying and v.may_send and v.queued < 2 else math.inf


class StepTimer(Participant):
    """Put first and last: the step path's duration per step."""

    name = "timer"

    def __init__(self):
        self.t0 = 0.0
        self.durations = []
        self.first = self

    def before_step(self, sim):
        if self is self.first:
            self.t0 = time.perf_counter()

    def after_step(self, sim, events):
        if self is not self.first:
            self.durations.append(time.perf_counter() - self.first.t0)


class _Timed:
    """Wall time spent in the recorder's start, after_step (the step path) and close, and the main
    thread's CPU in start and close (``cpu``; once per run: not the recurring cost)."""

    def __init__(self):
        self.t = {}
        self.cpu = 0.0

    def wrap(self, recorder):
        for name in ("start", "after_step", "close"):
            fn = getattr(recorder, name)

            def timed(*a, _fn=fn, _name=name):
                t0, c0 = time.perf_counter(), (time.thread_time() if _name != "after_step" else 0.0)
                try:
                    return _fn(*a)
                finally:
                    self.t[_name] = self.t.get(_name, 0.0) + time.perf_counter() - t0
                    if _name != "after_step":
                        self.cpu += time.thread_time() - c0

            setattr(recorder, name, timed)
        return recorder


class RssSampler(Participant):
    """The process's resident set size (MiB) every ``every_s`` simulated seconds."""

    name = "rss"

    def __init__(self, every_s: float = 900.0) -> None:
        self.every_s = every_s
        self.samples: list[tuple[float, float]] = []
        self._page = os.sysconf("SC_PAGE_SIZE")

    def after_step(self, sim, events):
        t = sim.vehicle.time_s
        if not self.samples or t - self.samples[-1][0] >= self.every_s:
            with open("/proc/self/statm") as f:
                self.samples.append((t, int(f.read().split()[1]) * self._page / 2**20))

    def growth_mib_per_h(self) -> float:
        """RSS growth per simulated hour from the end of the first hour (start-up and warm-up excluded)."""
        late = [(t, r) for t, r in self.samples if t >= 3600.0]
        if len(late) < 2:
            return math.nan
        return (late[-1][1] - late[0][1]) / ((late[-1][0] - late[0][0]) / 3600.0)


def _run(duration_s, speedup, recorder=None, extra=(), timed=False):
    """Fly the laps; ``timed``: time every step's path (a list that grows by a float a step: not in
    the memory runs, whose RSS it would raise by ~3 MiB per simulated hour)."""
    config = load_config(None)
    vehicle = build_vehicle(config, home=Home(37.4106, -6.0023, 0.0))
    first, last = StepTimer(), StepTimer()
    last.first = first
    parts = [Laps(), *extra] + ([recorder] if recorder is not None else [])
    if timed:
        parts = [first, *parts, last]
    sim = Simulation(vehicle, make_clock(config.period_s, speedup), parts, duration_s=duration_s)
    t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
    report = sim.run()
    wall, cpu, main = time.perf_counter() - t0, time.process_time() - c0, time.thread_time() - m0
    return wall, report, np.asarray(last.durations), cpu, main


def _run_event_driven(duration_s, recorder=None):
    """Fly the laps event-driven (:class:`sitl.runtime.batch.BatchRun`, as ``sitl-tools fly`` does):
    wall, CPU of every thread and CPU of the main thread (s)."""
    from sitl.runtime.batch import BatchRun, Lane

    vehicle = build_vehicle(load_config(None), home=Home(37.4106, -6.0023, 0.0))
    lane = Lane(vehicle, [Laps()] + ([recorder] if recorder is not None else []))
    t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
    BatchRun([lane], round(duration_s / 0.05)).run()
    return time.perf_counter() - t0, time.process_time() - c0, time.thread_time() - m0


def main() -> None:
    from sitl.runtime.recording import Recorder

    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30.0, help="simulated minutes in lockstep (default 30)")
    ap.add_argument("--paced-seconds", type=float, default=15.0, help="wall seconds at speed-up 1 (default 15)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--hours", type=float, default=8.0, help="simulated hours of the memory run (default 8)")
    ap.add_argument("--memory-run", metavar="FILE.rrd[:BATCH]|none", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_run:  # one memory run in this (fresh) process: print its RSS samples
        sampler = RssSampler()
        path, _, batch = args.memory_run.partition(":")
        recorder = None if path == "none" else Recorder(path, lockstep_batch=int(batch or 8192))
        _run(args.hours * 3600, 0.0, recorder, extra=[sampler])
        print(json.dumps(sampler.samples))
        return
    tmp = Path(tempfile.mkdtemp(prefix="bench-rec-"))
    os.environ.setdefault("XDG_CONFIG_HOME", str(tmp / "xdg-config"))
    os.environ.setdefault("XDG_DATA_HOME", str(tmp / "xdg-data"))
    duration = args.minutes * 60

    print(f"1. lockstep, {args.minutes:g} simulated minutes ({int(duration / 0.05)} steps), best of {args.repeat}")
    _run(10.0, 0.0, Recorder(tmp / "warmup.rrd"))  # imports and first-use costs out of the way
    plain = [_run(duration, 0.0) for _ in range(args.repeat)]
    base, base_cpu, base_main = min(p[0] for p in plain), min(p[3] for p in plain), min(p[4] for p in plain)
    runs = []
    for i in range(args.repeat):
        timer = _Timed()
        rec = timer.wrap(Recorder(tmp / f"lockstep{i}.rrd"))
        wall, report, _, cpu, main = _run(duration, 0.0, rec)
        runs.append((wall, cpu, timer.t, rec, main - timer.cpu))
    steps = report.steps
    wall, cpu, t, rec, main = min(runs, key=lambda r: r[4] + r[3].write_cpu_s)  # main: without start/close
    size = (tmp / "lockstep0.rrd").stat().st_size
    us = 1e6 / steps
    print(f"   without recorder  wall {base * us:6.2f} us/step, CPU (all threads) {base_cpu * us:6.2f} us/step")
    print(f"   with recorder     wall {wall * us:6.2f} us/step, CPU (all threads) {cpu * us:6.2f} us/step")
    print(f"   overhead          wall {100 * (wall - base) / base:5.1f} %, CPU {100 * (cpu - base_cpu) / base_cpu:5.1f} %")
    print(f"   of which: step path (after_step, wall) {t['after_step'] * us:5.2f} us/step "
          f"({100 * t['after_step'] / base:4.1f} % of a step); writer thread CPU {rec.write_cpu_s * us:5.2f} us/row; "
          f"start {t['start'] * 1e3:.1f} ms, close {t['close'] * 1e3:.1f} ms (once per run); {rec.batches} batches")
    marginal = (wall - t["start"] - t["close"] - base) / base
    print(f"   per-step wall overhead without the one-off start/close: {100 * marginal:5.1f} %")
    # CPU, not wall (on a shared machine the wall time includes waiting for a core), of the main
    # thread over the whole run (a clock read per call would cost more than the step path itself)
    # less its CPU in the one-off start and close, plus the writer thread's
    own_us = (main - base_main + rec.write_cpu_s) * us
    own_share = 100 * own_us / (base_main * us)
    print(f"   the recorder's own CPU: {own_us:5.2f} us/step (main thread +{(main - base_main) * us:.2f}, writer "
          f"thread {rec.write_cpu_s * us:.2f}) = {own_share:.1f} % of a {base_main * us:.2f} us step (main-thread CPU "
          f"without the recorder)")
    print(f"   Rerun's own threads (encoding, compression, file): {(cpu - base_cpu) * us - own_us:5.2f} us/step CPU")

    floor_cpu, floor_send, floor_steps = _rerun_floor(duration, tmp, args.repeat)
    floor_us, floor_share = floor_cpu * 1e6 / floor_steps, 100 * floor_cpu / floor_steps / (base_main / steps)
    print(f"   Rerun's floor: the SDK alone given this recording's columns ready (its send_columns calls "
          f"made again): {floor_us:5.2f} us/step CPU (send path {floor_send * 1e6 / floor_steps:.2f}, its "
          f"threads the rest) = {floor_share:.1f} % of the step")

    print(f"\n1b. event-driven lockstep (BatchRun, as sitl-tools fly runs): the same mission, best of {args.repeat}")
    plain_ed = [_run_event_driven(duration) for _ in range(args.repeat)]
    ed_wall, ed_cpu, ed_main = (min(p[k] for p in plain_ed) for k in range(3))
    ed_runs = []
    for i in range(args.repeat):
        ed_rec = Recorder(tmp / f"event_driven{i}.rrd")
        ed_runs.append((*_run_event_driven(duration, ed_rec), ed_rec))
    ed_w, ed_c, ed_m, ed_rec = min(ed_runs, key=lambda r: r[2] + r[3].write_cpu_s)
    ed_own = (ed_m - ed_main + ed_rec.write_cpu_s) * us
    print(f"   without recorder  wall {ed_wall * us:6.2f} us/step, CPU (all threads) {ed_cpu * us:6.2f} us/step")
    print(f"   with recorder     wall {ed_w * us:6.2f} us/step, CPU (all threads) {ed_c * us:6.2f} us/step "
          f"(start and close included)")
    ed_share = 100 * ed_own / (ed_main * us)
    print(f"   the recorder's own CPU: {ed_own:5.2f} us/step (main thread +{(ed_m - ed_main) * us:.2f} with start and "
          f"close, writer thread {ed_rec.write_cpu_s * us:.2f}) = {ed_share:.0f} % of a {ed_main * us:.2f} us step")

    print(f"\n2. speed-up 1, {args.paced_seconds:g} s of real time")
    for label, recorder in (("without recorder", None), ("with recorder", Recorder(tmp / "paced.rrd",
                                                                                   compact=False))):
        wall, report, d, *_ = _run(args.paced_seconds, 1.0, recorder, timed=True)
        d = d * 1e6
        print(f"   {label:17s} step path mean {d.mean():6.1f} us, p99 {np.percentile(d, 99):7.1f} us, "
              f"max {d.max():7.1f} us; {report.missed_deadlines} missed deadlines")
    # the batches a paced run at speed-up 1 makes (20 rows, one per wall second), reproduced in
    # lockstep over the same simulated time, before and after the compaction at close
    small = Recorder(tmp / "small.rrd", lockstep_batch=20, compact=False)
    _run(duration, 0.0, small)
    small_raw = (tmp / "small.rrd").stat().st_size
    from sitl.runtime.recording import compact_rrd

    t0 = time.perf_counter()
    compact_rrd(tmp / "small.rrd")
    compact_s = time.perf_counter() - t0
    small_compact = (tmp / "small.rrd").stat().st_size

    per_h = 60 / args.minutes
    print(f"\n3. file size per simulated hour (extrapolated linearly from {args.minutes:g} simulated minutes)")
    print(f"   lockstep recording: {size / 1e6:.2f} MB -> {size / 1e6 * per_h:.1f} MB/h")
    print(f"   1 s batches (as paced at speed-up 1): {small_raw / 1e6 * per_h:.1f} MB/h as written, "
          f"{small_compact / 1e6 * per_h:.1f} MB/h after the compaction at close "
          f"(which took {compact_s:.2f} s for {args.minutes:g} min)")

    rss, plot_peak = {}, math.nan
    if args.hours > 0:
        plot_peak = _memory(args, tmp, rss)
    else:
        print("\n4. memory: skipped (--hours 0)")

    print("\n5. budgets (issue 14)")
    print(f"   recording overhead: {own_share:.1f} % of a lockstep step (the recorder's main-thread step path and "
          f"writer thread; budget < 25 %); the whole process's CPU: {100 * (cpu - base_cpu) / base_cpu:+.1f} %; "
          f"event-driven: {ed_share:.0f} % of its {ed_main * us:.2f} us step")
    print(f"   of which Rerun's floor (section 1): {floor_share:.1f} % of the step, whatever the recorder does "
          f"before the SDK")
    print(f"   paced file: {small_compact / 1e6 * per_h:.1f} MB per simulated hour (budget < 50)")
    if rss:
        growth = {k: v.growth_mib_per_h() for k, v in rss.items()}
        print("   RSS growth after the first hour: " + ", ".join(f"{k} {g:+.2f} MiB/h" for k, g in growth.items())
              + " (budget: flat)")
        print(f"   plot of {args.hours:g} h: {plot_peak:.0f} MiB (budget < 1024)")


class _Capture:
    """A recording stream that keeps every ``send_columns`` call's arguments (the SDK's column objects,
    built) as it forwards them: what the recorder hands the SDK, to be handed to it again."""

    def __init__(self, stream):
        self._stream, self.calls = stream, []

    def send_columns(self, *args, **kwargs):
        self.calls.append((args, kwargs))
        return self._stream.send_columns(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _rerun_floor(duration_s: float, tmp: Path, repeat: int) -> tuple[float, float, int]:
    """The least the Rerun SDK itself spends recording the mission: a lockstep run's ``send_columns``
    calls captured, then made again, their columns ready, on a fresh stream to a file (the SDK's send
    path, encoding, LZ4 compression, writing and the footer's index), ``repeat`` times. Nothing of the
    recorder runs in the replay: what it costs beyond the SDK's own work is on top of this. Returns the
    best process CPU (s), that of its calling thread (the send path), and the steps flown."""
    import rerun as rr

    from sitl.runtime.recording import recorder as recorder_module

    captures = []
    opened = recorder_module.open_stream

    def capturing(*args, **kwargs):
        captures.append(_Capture(opened(*args, **kwargs)))
        return captures[-1]

    recorder_module.open_stream = capturing
    try:
        _, report, *_ = _run(duration_s, 0.0, recorder_module.Recorder(tmp / "captured.rrd"))
    finally:
        recorder_module.open_stream = opened
    calls = captures[0].calls
    best, best_send = math.inf, math.inf
    for _ in range(repeat):
        rec = rr.RecordingStream("hero-sitl-floor", send_properties=False)
        c0, t0 = time.process_time(), time.thread_time()
        rec.save(str(tmp / "floor.rrd"))
        for args, kwargs in calls:
            rec.send_columns(*args, **kwargs)
        send = time.thread_time() - t0
        rec.flush(timeout_sec=60.0)
        rec.disconnect()
        cpu = time.process_time() - c0
        if cpu < best:
            best, best_send = cpu, send
    return best, best_send, report.steps


def _memory(args, tmp: Path, rss: dict) -> float:
    """Section 4 (fills ``rss``: label -> RssSampler); the peak RSS of the plot, MiB."""
    print(f"\n4. memory over {args.hours:g} simulated hours, lockstep, RSS every simulated 15 min "
          f"(each run in a fresh process)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    paced_hours = min(args.hours, 2.0)  # 20-row batches are slow to write in lockstep: at most 2 h
    for label, flag, hours in (("without recorder", "none", args.hours), ("with recorder", str(tmp / "long.rrd"),
                               args.hours), (f"1 s batches ({paced_hours:g} h)", f"{tmp / 'long_paced.rrd'}:20",
                                             paced_hours)):
        done = subprocess.run([sys.executable, __file__, "--memory-run", flag, "--hours", str(hours)],
                              capture_output=True, text=True, env=env)
        if done.returncode != 0:
            print(f"   {label}: the run failed: {done.stderr.strip().splitlines()[-1:]}")
            continue
        samples = json.loads(done.stdout.strip().splitlines()[-1])
        sampler = rss[label] = RssSampler()
        sampler.samples = [tuple(x) for x in samples]
        mid = sampler.samples[len(sampler.samples) // 2]
        print(f"   {label:19s} RSS start {sampler.samples[0][1]:6.1f}, middle ({mid[0] / 3600:.1f} h) {mid[1]:6.1f}, "
              f"end {sampler.samples[-1][1]:6.1f} MiB; growth after the first hour "
              f"{sampler.growth_mib_per_h():+5.2f} MiB/h")
    long_mb = (tmp / "long.rrd").stat().st_size / 1e6
    t0 = time.perf_counter()
    plot = subprocess.Popen([sys.executable, "-m", "tools.cli", "plot", str(tmp / "long.rrd"), "--out",
                             str(tmp / "long_plots")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, usage = os.wait4(plot.pid, 0)  # this child's own peak, not the largest of all children
    plot_s = time.perf_counter() - t0
    plot.returncode = os.waitstatus_to_exitcode(status)
    plot_peak = usage.ru_maxrss / 2**10
    print(f"   sitl-tools plot of that {long_mb:.0f} MB recording: exit {plot.returncode}, peak RSS "
          f"{plot_peak:.0f} MiB, {plot_s:.1f} s wall")
    return plot_peak


if __name__ == "__main__":
    main()
