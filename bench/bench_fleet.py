"""Benchmark of a paced fleet: numbers only, no pass/fail on time.

Runs the real ``sitl --count N --transport mavlink udp:127.0.0.1:PORT`` at
real time (speed-up 1) as a child process, every vehicle streaming its
default telemetry to one ground-station port (system ids 1..N) where this
script counts what arrives, and prints the simulator's own report: steps,
missed deadlines (a step that started more than one period late) and the
worst lateness, plus the child's CPU use and the telemetry received per
vehicle.

    python bench/bench_fleet.py [--count 50] [--duration 600]
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import socket
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pymavlink import mavutil  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
TICK = os.sysconf("SC_CLK_TCK")
REPORT = re.compile(r"stopped \((?P<why>[^)]*)\): (?P<steps>\d+) steps, .* (?P<missed>\d+) missed deadlines"
                    r"(?: \(worst (?P<worst>[\d.]+) ms late\))?")


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


class Sink:
    """A ground station's UDP port: counts the MAVLink messages of each system id."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.counts: collections.Counter = collections.Counter()
        self.stop = threading.Event()
        self.mav = mavutil.mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:
                continue
            for m in msgs:
                self.counts[m.get_srcSystem()] += 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=50, help="vehicles (default 50)")
    parser.add_argument("--duration", type=float, default=600.0, help="simulated = wall seconds (default 600)")
    args = parser.parse_args()
    sink = Sink()
    env = dict(os.environ, PYTHONPATH=os.path.abspath(ROOT))
    cmd = [sys.executable, "-m", "sitl", "--count", str(args.count), "--transport", "mavlink",
           f"udp:127.0.0.1:{sink.port}", "--speedup", "1", "--duration", str(args.duration)]
    t0 = time.monotonic()
    child = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True, env=env)
    cpu = 0.0
    lines = []

    def read_err():
        for line in child.stderr:
            lines.append(line.rstrip())

    reader = threading.Thread(target=read_err, daemon=True)
    reader.start()
    while child.poll() is None:
        try:
            cpu = cpu_seconds(child.pid)
        except OSError:
            break
        time.sleep(0.5)
    wall = time.monotonic() - t0
    reader.join(5)
    sink.stop.set()
    report = next((REPORT.search(line) for line in lines if REPORT.search(line)), None)
    print(f"fleet of {args.count} vehicles, MAVLink udp: to one port, paced at real time for {args.duration:g} s")
    if report is None:
        print("  no run report from sitl; its last lines:\n    " + "\n    ".join(lines[-5:]))
        return 1
    print(f"  steps {report['steps']} ({report['why']}), missed deadlines {report['missed']}"
          + (f", worst {report['worst']} ms late" if report["worst"] else ""))
    print(f"  child CPU {cpu:.1f} s over {wall:.1f} s wall ({100 * cpu / wall:.0f} % of one core)")
    per = [sink.counts.get(i, 0) / args.duration for i in range(1, args.count + 1)]
    print(f"  telemetry received: {len([p for p in per if p > 0])} system ids, "
          f"{min(per):.1f}..{max(per):.1f} messages/s per vehicle, {sum(per):.0f} messages/s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
