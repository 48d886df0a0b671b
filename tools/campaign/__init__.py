"""``sitl-tools campaign SPEC.toml --out DIR``: Monte-Carlo campaigns of single-vehicle flights.

    sitl-tools campaign fig8.toml --out runs/fig8                 # every core of this machine
    sitl-tools campaign fig8.toml --out runs/fig8 --backend dask --scheduler tcp://10.0.0.5:8786
    sitl-tools campaign fig8.toml --out runs/fig8 --rerun-worst 5 # and record the 5 worst as .rrd
    sitl-tools campaign fig8.toml --run 1234                      # fly run 1234 alone, print its row

The spec (:mod:`tools.campaign.spec`) names the mission, the number of runs
and the distributions; every run is ``sitl-tools fly`` with the configuration
drawn for it (:mod:`tools.campaign.runs`). Shards of runs go to a backend
(:mod:`tools.campaign.backends`); each finished shard is saved at once, so
running the same command again resumes an interrupted campaign. Then the
results table, the summary and the plots (:mod:`tools.campaign.results`).

Exit status: 0 when the campaign finished (however many runs failed), 1 if
it could not (a worker kept dying, the rerun of a run disagreed with the
campaign), 2 for a usage or spec error.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "run", "ProgressBar"]


class ProgressBar:
    """``update(done_runs, failed)``: a bar with the elapsed time and an ETA on standard error, if a terminal."""

    def __init__(self, total: int, already: int = 0, stream=None, width: int = 30) -> None:
        self.stream = stream or sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.already, self.width = total, already, width
        self._t0 = time.monotonic()

    def update(self, done: int, failed: int) -> None:
        if not self.enabled or self.total <= 0:
            return
        elapsed = time.monotonic() - self._t0
        new = done - self.already
        eta = elapsed / new * (self.total - done) if new > 0 else math.nan
        filled = int(self.width * done / self.total)
        bar = "#" * filled + "." * (self.width - filled)
        eta_text = "--:--" if not math.isfinite(eta) else _clock(eta)
        self.stream.write(f"\rcampaign [{bar}] {done}/{self.total} runs, {failed} failed, "
                          f"{_clock(elapsed)} elapsed, ETA {eta_text} ")
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from tools.campaign.backends import BACKENDS

    parser.add_argument("spec", metavar="SPEC.toml", help="the campaign: mission, runs, distributions")
    parser.add_argument("--out", metavar="DIR",
                        help="output folder (created; an interrupted campaign's folder resumes it); "
                             "required but with --run")
    parser.add_argument("--backend", choices=sorted(BACKENDS), default="local",
                        help="local processes (default) or a Dask distributed cluster")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="worker processes (local, or a local Dask cluster); default: every core")
    parser.add_argument("--scheduler", metavar="ADDR", help="a running Dask scheduler, e.g. tcp://HOST:8786")
    parser.add_argument("--rerun-worst", type=int, default=0, metavar="K",
                        help="re-fly the K worst runs alone and record each as DIR/worst/run-NNNNNN.rrd")
    parser.add_argument("--run", type=int, metavar="K", help="fly run K alone and print its row as JSON (no campaign)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def run(args: argparse.Namespace) -> int:
    import logging

    from sitl.runtime.participant import UserError
    from tools.campaign.spec import load_spec

    log = logging.getLogger("sitl.campaign")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: must be >= 1")
    if args.rerun_worst < 0:
        raise UserError(f"--rerun-worst {args.rerun_worst}: must be >= 0")
    if args.run is not None:
        extra = [flag for flag, given in (("--out", args.out is not None), ("--backend", args.backend != "local"),
                                          ("--workers", args.workers is not None),
                                          ("--scheduler", args.scheduler is not None),
                                          ("--rerun-worst", args.rerun_worst > 0), ("--no-plots", args.no_plots))
                 if given]
        if extra:
            raise UserError(f"--run {args.run} flies one run alone and prints its row: {', '.join(extra)} "
                            f"{'is' if len(extra) == 1 else 'are'} for a campaign")
    spec = load_spec(args.spec)
    if args.run is not None:
        from tools.campaign.runs import run_one

        row, _ = run_one(spec, args.run)
        print(json.dumps(row, allow_nan=True))
        return 0
    if args.out is None:
        raise UserError("--out DIR is required (the campaign's output folder)")
    from tools.campaign.backends import BACKENDS
    from tools.campaign.results import OutputFolder, plot, summarise
    folder = OutputFolder(args.out, spec, Path(args.spec).read_text(encoding="utf-8"))
    shards = folder.shard_runs()
    done = folder.done_shards() & set(shards)
    pending = {i: runs for i, runs in shards.items() if i not in done}
    done_runs = sum(len(shards[i]) for i in done)
    if done:
        print(f"resuming {folder.path}: {len(done)} of {len(shards)} shards already flown", file=sys.stderr)
    bar = ProgressBar(spec.runs, done_runs)
    counts = {"runs": done_runs, "failed": 0}

    def on_result(result) -> None:
        folder.write_shard(result)
        counts["runs"] += len(result.rows)
        counts["failed"] += sum(1 for r in result.rows if r["failed"])
        bar.update(counts["runs"], counts["failed"])

    t0 = time.monotonic()
    if pending:
        try:
            BACKENDS[args.backend](spec, pending, on_result, workers=args.workers, scheduler=args.scheduler)
        except KeyboardInterrupt:
            print(f"\ninterrupted: {counts['runs']} of {spec.runs} runs saved in {folder.path}; "
                  "run the same command to resume", file=sys.stderr)
            return 130
        except RuntimeError as exc:
            print(f"sitl-tools campaign: {exc}", file=sys.stderr)
            return 1
    wall = time.monotonic() - t0
    table = folder.assemble()
    summary = summarise(spec, table)
    text = folder.write_summary(summary)
    if not args.no_plots:
        plot(spec, table, folder.path / "plots")
    sys.stdout.write(text)
    flown = spec.runs - done_runs
    if flown:
        print(f"{flown} runs flown in {wall:.1f} s wall ({flown / wall:.0f} runs/s, backend {args.backend})")
    if args.rerun_worst:
        return _rerun_worst(spec, table, folder.path, args.rerun_worst, log)
    return 0


_COMPARED = ("max_tracking_error_m", "mean_tracking_error_m", "duration_s", "flight_time_s", "saturated_fraction")
RERUN_TOLERANCE = 1e-6


def _rerun_worst(spec, table, out: Path, k: int, log) -> int:
    """Re-fly the ``k`` worst runs alone, recorded; 1 if any disagrees with the campaign beyond 1e-6."""
    from sitl.runtime.recording import Recorder
    from tools.campaign.results import worst_runs
    from tools.campaign.runs import run_one

    worst_dir = out / "worst"
    worst_dir.mkdir(exist_ok=True)
    rows = {r["run"]: r for r in table.to_pylist()}
    status = 0
    for run_index in worst_runs(table, k):
        path = worst_dir / f"run-{run_index:06d}.rrd"
        row, _ = run_one(spec, run_index, participants=[Recorder(path)])
        mine = rows[run_index]
        diff = max((abs(row[c] - mine[c]) for c in _COMPARED
                    if not (math.isnan(row[c]) and math.isnan(mine[c]))), default=0.0)
        same = diff <= RERUN_TOLERANCE and row["completed"] == mine["completed"]
        print(f"run {run_index} re-flown: {'completed' if row['completed'] else 'NOT completed'}, max tracking "
              f"error {row['max_tracking_error_m']:.4f} m (campaign {mine['max_tracking_error_m']:.4f} m), "
              f"{'same numbers' if same else f'DIFFERS by {diff:g}'}; recorded {path}")
        if not same:
            status = 1
    return status
