"""Command-to-ack latency of the dsp transport over a real pseudo-terminal.

Run ``python bench/bench_dsp_latency.py``. Starts ``sitl --transport dsp
--port pty --speedup 1`` (a separate process, as a real Bridge Module would
see it), opens the printed path with pyserial and times PING round trips:
from writing the frame to decoding its ack. Prints median, p90, p99 and max,
with the state stream off and on (all groups, 20 frames/s), then PV_READ,
then PING right after a burst of noise that ends in a bogus frame opening
(``24 43 FF``): the inter-byte timeout (50 ms) is what lets that PING out, so
these round trips are 50 ms plus the reader's poll (<= 10 ms) plus the rest.

``--in-process`` runs the simulator in a thread of this process instead, and
``--no-wake`` (with it) disables the clock's servicing of queued calls
between steps (``Clock.notify``), showing what the latency is when a command
waits for the next 50 ms step. No pass/fail: these are numbers to compare
(the goal is p99 < 5 ms at speed-up 1).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from protocol.dsp import ReadPort, StateTxOff, StateTxOn  # noqa: E402
from protocol.dsp.bridge import BridgeClient  # noqa: E402


def start_subprocess(speedup: float):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "sitl", "--transport", "dsp", "--port", "pty",
                             "--speedup", str(speedup), "--log-level", "error"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    if not line.startswith("DSP pseudo-terminal: "):
        proc.kill()
        raise SystemExit(f"unexpected first line from sitl: {line!r}")
    return proc, line.split(": ", 1)[1].strip()


def start_in_process(speedup: float, wake: bool):
    from model.units import Home
    from protocol.dsp.transport import DspTransport
    from sitl.runtime.clock import make_clock
    from sitl.runtime.config import Config
    from sitl.runtime.simulation import Simulation, build_vehicle

    config = Config()
    vehicle = build_vehicle(config, home=Home(37.4106, -6.0023, 0.0))
    transport = DspTransport("pty", announce=None)
    transport.open()
    clock = make_clock(config.period_s, speedup)
    if not wake:
        clock.notify = lambda: None  # calls wait for the next step, as before the clock could service them
    sim = Simulation(vehicle, clock, [transport])
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    return sim, thread, transport.path


def measure(bridge: BridgeClient, make_command, count: int) -> list[float]:
    out = []
    for _ in range(count):
        command = make_command()
        t0 = time.perf_counter()
        answer = bridge.request(command, timeout=5.0)
        out.append(time.perf_counter() - t0)
        assert not hasattr(answer, "reason"), answer  # an ack, not an error
    return out


def after_noise(bridge: BridgeClient, count: int) -> list[float]:
    """PING round trips, each sent right after 1-4096 random bytes and a bogus opening that swallows it."""
    import numpy as np

    rng = np.random.default_rng(2024)
    out = []
    for _ in range(count):
        noise = rng.integers(0, 256, int(rng.integers(1, 4097)), dtype=np.uint8).tobytes()
        bridge.send_raw(noise + bytes([0x24, 0x43, 0xFF]))
        command = _ping(bridge)
        t0 = time.perf_counter()
        answer = bridge.request(command, timeout=5.0)
        out.append(time.perf_counter() - t0)
        assert not hasattr(answer, "reason"), answer
    return out


def report(name: str, seconds: list[float]) -> None:
    ms = sorted(s * 1e3 for s in seconds)
    n = len(ms)
    print(f"{name:<40} n={n:5d}  median {statistics.median(ms):7.3f} ms  p90 {ms[int(0.90 * (n - 1))]:7.3f} ms  "
          f"p99 {ms[int(0.99 * (n - 1))]:7.3f} ms  max {ms[-1]:7.3f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000, help="round trips per case (default 1000)")
    parser.add_argument("--speedup", type=float, default=1.0)
    parser.add_argument("--in-process", action="store_true", help="simulator in a thread of this process")
    parser.add_argument("--no-wake", action="store_true", help="(with --in-process) no servicing between steps")
    args = parser.parse_args()
    if args.no_wake and not args.in_process:
        parser.error("--no-wake needs --in-process")

    if args.in_process:
        sim, thread, path = start_in_process(args.speedup, not args.no_wake)
        where = "in-process" + (", no wake between steps" if args.no_wake else "")
    else:
        proc, path = start_subprocess(args.speedup)
        where = "sitl subprocess"
    print(f"Python {sys.version.split()[0]}; {where}; speed-up {args.speedup:g}; pty {path}")
    try:
        with BridgeClient.open(path) as bridge:
            bridge.ping(timeout=10.0)  # the link is up
            bridge.request(StateTxOff())
            report("PING, state stream off", measure(bridge, lambda: _ping(bridge), args.count))
            bridge.request(StateTxOn())
            report("PING, state stream on (all groups)", measure(bridge, lambda: _ping(bridge), args.count))
            report("PV_READ 10119, state stream on", measure(bridge, lambda: ReadPort(10119), args.count))
            report("PING after noise + '24 43 FF', stream on", after_noise(bridge, max(10, args.count // 10)))
            pipelined(bridge, 20_000)
    finally:
        if args.in_process:
            sim.stop()
            thread.join(5)
        else:
            proc.stdin.write("q\n")
            proc.stdin.flush()
            proc.wait(10)


def pipelined(bridge: BridgeClient, n: int) -> None:
    """``n`` PINGs in one write: how fast the whole path (read, decode, execute, ack, write) goes."""
    from protocol.dsp import Ping, PingAck, encode

    first = bridge.next_token()
    tokens = [first + k for k in range(n)]
    data = b"".join(encode(Ping(t)) for t in tokens)
    mark = bridge.cursor
    t0 = time.perf_counter()
    bridge.send_raw(data)
    bridge.wait_for(lambda m: isinstance(m, PingAck) and m.token == tokens[-1], 60.0, mark)
    seconds = time.perf_counter() - t0
    acks = [m.token for m in bridge.messages(PingAck, since=mark)]
    assert acks == tokens, "acks lost or out of order"
    print(f"{'pipelined PINGs, state stream on':<40} n={n:5d}  {n / seconds:,.0f} commands/s  "
          f"{len(data) / seconds / 1e6:.2f} MB/s in ({len(data) / seconds / (115200 / 10):.0f}x line rate), "
          f"every ack in order")


def _ping(bridge: BridgeClient):
    from protocol.dsp import Ping

    return Ping(bridge.next_token())


if __name__ == "__main__":
    main()
