"""Benchmark of the MAVLink transport: numbers only, no pass/fail on time.

Runs the real ``sitl --transport mavlink`` as a child process at speed-up 1
with two pymavlink ground stations listening on loopback (the vehicle's two
``udp:`` endpoints point at them), and measures

* command-to-ack latency (COMMAND_LONG -> COMMAND_ACK, median and p99), which
  must not wait for the next 50 ms control step;
* mission upload time for 100 and 1,000 items;
* the vehicle process's CPU use while it streams the default telemetry to the
  two ground stations, from ``/proc/PID/stat`` over 10 s, next to the same
  simulator with no transport;
* what MAVLink 2 signing costs: packing and checking one frame signed and
  unsigned (in-process), and command-to-ack latency again with
  ``--signing-key`` and a signing ground station.

    python bench/bench_mavlink.py [--commands N] [--cpu-seconds S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pymavlink import mavutil  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from protocol.mavlink.dialect import mavlink as mav  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime + stime


def start_sitl(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sitl", *args, "--log-level", "warning"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            cwd=os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def listener() -> mavutil.mavfile:
    return mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                      dialect="common")


class Drain(threading.Thread):
    """Reads a ground station's socket so its telemetry is consumed (and counted)."""

    def __init__(self, conn) -> None:
        super().__init__(daemon=True)
        self.conn = conn
        self.count = 0
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            if self.conn.recv_match(blocking=True, timeout=0.2) is not None:
                self.count += 1


def latency(conn, n: int) -> list[float]:
    out = []
    for i in range(n):
        speed = 1.0 + (i % 2) * 0.1  # alternate, so no command is a retry of the previous one
        t0 = time.perf_counter()
        conn.mav.command_long_send(1, 1, mav.MAV_CMD_DO_CHANGE_SPEED, 0, 1, speed, -1, 0, 0, 0, 0)
        while True:
            m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
            if m is None:
                raise RuntimeError("no COMMAND_ACK")
            if m.command == mav.MAV_CMD_DO_CHANGE_SPEED:
                break
        out.append(time.perf_counter() - t0)
    return out


def upload(conn, n: int) -> float:
    items = []
    for i in range(n):
        lat = int((37.4106 + 1e-5 * (i % 50)) * 1e7)
        lon = int((-6.0023 + 1e-5 * (i // 50)) * 1e7)
        items.append(mav.MAVLink_mission_item_int_message(1, 1, i, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                          mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0,
                                                          float("nan"), lat, lon, 5.0, 0))
    t0 = time.perf_counter()
    conn.mav.mission_count_send(1, 1, n, 0)
    while True:
        m = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=5.0)
        if m is None:
            raise RuntimeError("mission upload stalled")
        if m.get_type() == "MISSION_ACK":
            if m.type != mav.MAV_MISSION_ACCEPTED:
                raise RuntimeError(f"mission refused: {m.type}")
            return time.perf_counter() - t0
        conn.mav.send(items[m.seq])


def signing_cost(n: int = 10000) -> None:
    """Microseconds to pack and to check one frame, without and with a signing key (in-process)."""
    from protocol.mavlink.codec import Decoder, Encoder
    from protocol.mavlink.signing import Signing

    key = Signing(bytes(range(32)))
    msg = mav.MAVLink_global_position_int_message(1, 374106000, -60023000, 12000, 0, 0, 0, 0, 0)
    results = {"unsigned": (1.0, 1.0), "signed": (1.0, 1.0)}
    for _ in range(5):  # alternating rounds, the best of each: a shared machine's noise left out
        for name, signing in (("unsigned", None), ("signed", key)):
            enc = Encoder(1, signing=signing, epoch=time.time)
            t0 = time.perf_counter()
            frames = [enc.encode(msg) for _ in range(n)]
            packed = (time.perf_counter() - t0) / n
            dec = Decoder(signing, time.time)
            t0 = time.perf_counter()
            for frame in frames:
                dec.datagram(frame)
            checked = (time.perf_counter() - t0) / n
            results[name] = (min(results[name][0], packed), min(results[name][1], checked))
    (pu, cu), (ps, cs) = results["unsigned"], results["signed"]
    print(f"signing cost per frame (GLOBAL_POSITION_INT, {n} frames): pack {pu * 1e6:.1f} -> {ps * 1e6:.1f} us, "
          f"parse {cu * 1e6:.1f} -> {cs * 1e6:.1f} us (+{(ps - pu) * 1e6:.1f} / +{(cs - cu) * 1e6:.1f} us)")


def signed_latency(n: int) -> None:
    import tempfile

    from protocol.mavlink.transport import load_key

    with tempfile.NamedTemporaryFile("w", suffix=".key", delete=False) as f:
        f.write("bench passphrase\n")
    key = load_key(f.name)
    gcs = listener()
    gcs.setup_signing(key, sign_outgoing=True)
    proc = start_sitl("--transport", "mavlink", f"udp:127.0.0.1:{gcs.port.getsockname()[1]}", "--speedup", "1",
                      "--signing-key", f.name)
    try:
        if gcs.wait_heartbeat(timeout=30) is None:
            raise RuntimeError("no heartbeat from sitl: " + proc.stderr.read())
        time.sleep(1.0)
        lat = latency(gcs, n)
        print(f"command -> ack latency with signing ({len(lat)} COMMAND_LONG, both ways signed): "
              f"median {statistics.median(lat) * 1e3:.2f} ms, p99 {percentile(lat, 0.99) * 1e3:.2f} ms")
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        gcs.close()
        os.unlink(f.name)


def percentile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q * (len(values) - 1))))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commands", type=int, default=500, help="commands timed (default 500)")
    parser.add_argument("--cpu-seconds", type=float, default=10.0, help="CPU measurement window (default 10)")
    args = parser.parse_args()

    a, b = listener(), listener()
    ports = [c.port.getsockname()[1] for c in (a, b)]
    proc = start_sitl("--transport", "mavlink", *(f"udp:127.0.0.1:{p}" for p in ports), "--speedup", "1")
    try:
        for c in (a, b):
            if c.wait_heartbeat(timeout=30) is None:
                raise RuntimeError("no heartbeat from sitl: " + proc.stderr.read())
            c.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        drain_b = Drain(b)
        drain_b.start()
        time.sleep(1.0)  # let start-up settle before measuring

        # 1. command-to-ack latency at speed-up 1
        lat = latency(a, args.commands)
        print(f"command -> ack latency at speed-up 1 ({len(lat)} COMMAND_LONG, 50 ms control period): "
              f"median {statistics.median(lat) * 1e3:.2f} ms, p99 {percentile(lat, 0.99) * 1e3:.2f} ms, "
              f"max {max(lat) * 1e3:.2f} ms")

        # 2. mission upload
        for n in (100, 1000):
            seconds = upload(a, n)
            print(f"mission upload, {n} items (pymavlink, loopback, speed-up 1): {seconds:.3f} s "
                  f"({seconds / n * 1e3:.2f} ms per item)")

        # 3. CPU while streaming the default telemetry to two ground stations
        drain_a = Drain(a)
        drain_a.start()
        time.sleep(0.5)
        c0, w0, n0 = cpu_seconds(proc.pid), time.monotonic(), drain_a.count + drain_b.count
        time.sleep(args.cpu_seconds)
        c1, w1, n1 = cpu_seconds(proc.pid), time.monotonic(), drain_a.count + drain_b.count
        mavlink_cpu = (c1 - c0) / (w1 - w0)
        print(f"vehicle process CPU, default telemetry to two ground stations at speed-up 1: "
              f"{mavlink_cpu * 100:.1f} % of one core ({(n1 - n0) / (w1 - w0):.0f} messages/s received)")
        for drain in (drain_a, drain_b):
            drain.stop.set()
            drain.join(timeout=2)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        a.close()
        b.close()

    base = start_sitl("--transport", "none", "--speedup", "1")
    try:
        time.sleep(3.0)
        c0, w0 = cpu_seconds(base.pid), time.monotonic()
        time.sleep(args.cpu_seconds)
        c1, w1 = cpu_seconds(base.pid), time.monotonic()
        print(f"the same simulator with --transport none: {(c1 - c0) / (w1 - w0) * 100:.1f} % of one core "
              f"(MAVLink adds {(mavlink_cpu - (c1 - c0) / (w1 - w0)) * 100:.1f} points)")
    finally:
        base.terminate()
        base.wait(timeout=10)

    # 4. signing
    signing_cost()
    signed_latency(max(50, args.commands // 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
