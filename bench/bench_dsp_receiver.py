"""Throughput of the DSP frame receiver (``protocol.dsp.Receiver``), in pure Python.

Run ``python bench/bench_dsp_receiver.py``. Prints bytes/s, frames/s and the
multiple of the 115200-baud line rate (11520 bytes/s with 8N1) for:

a. 4 MB of random bytes (seeded) into the DSP-side receiver;
b. a stream of valid mixed PC->DSP frames (waypoints and commands);
c. a stream of state frames (all groups) into the Bridge-side receiver;
d. stream (b) fed one byte per call, as a naive serial loop would;
e. stream (b) as the transport's reader feeds it: each chunk stamped with a
   time and followed by a poll (the inter-byte timeout's bookkeeping).

Each case is fed in 4096-byte chunks (like serial reads) except (d); the best
of a few repeats is reported. No pass/fail: these are numbers to compare.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from protocol.dsp import (  # noqa: E402
    AngularRates,
    Attitude,
    CartesianWaypoint,
    ClearWaypoints,
    Direction,
    GeoWaypoint,
    Hover,
    Ping,
    Position,
    ReadPort,
    Receiver,
    Resume,
    Rotor,
    Servos,
    StateReport,
    StateTxOn,
    Status,
    Velocity,
    WritePort16,
    WritePort32,
    encode,
)

LINE_RATE = 115200 / 10  # bytes/s: 8N1 is 10 bits a byte


def mixed_pc_stream(n_frames: int, rng: np.random.Generator) -> bytes:
    frames = []
    for k in range(n_frames):
        kind = k % 8
        if kind == 0:
            msg = GeoWaypoint(int(rng.integers(-900_000_000, 900_000_000)), int(rng.integers(-1_800_000_000, 1_800_000_000)),
                              int(rng.integers(0, 100_000)), 0.5)
        elif kind == 1:
            msg = CartesianWaypoint(5.0, -2.5, 3.0, 1.5)
        elif kind == 2:
            msg = WritePort16(10000, 0x7F)
        elif kind == 3:
            msg = WritePort32(10119, int(rng.integers(1, 5000)))
        elif kind == 4:
            msg = ReadPort(10119)
        elif kind == 5:
            msg = Ping(int(rng.integers(0, 2**32)))
        elif kind == 6:
            msg = (Hover(), Resume(), StateTxOn(), ClearWaypoints())[k // 8 % 4]
        else:
            msg = GeoWaypoint(374106000, -60023000, 10000, 0.0)
        frames.append(encode(msg))
    return b"".join(frames)


def state_stream(n_frames: int) -> bytes:
    frames = []
    for k in range(n_frames):
        frames.append(encode(StateReport.of(
            10 * k,
            position=Position(374106000 + k, -60023000 - k, 2000),
            velocity=Velocity(100, -200, 5),
            attitude=Attitude(0.01, -0.02, 1.5),
            rates=AngularRates(0.001, 0.002, -0.003),
            rotor=Rotor(1350),
            servos=Servos(100, -50, 25, 0, 800),
            status=Status(1, 0, 0, 3, 16),
        )))
    return b"".join(frames)


def run(direction: Direction, data: bytes, chunk: int, repeats: int, timed: bool = False) -> tuple[float, int]:
    """Best seconds over ``repeats`` runs, and the number of events (``timed``: stamp and poll each chunk)."""
    best = float("inf")
    count = 0
    for _ in range(repeats):
        rx = Receiver(direction)
        t0 = time.perf_counter()
        count = 0
        if timed:
            now = 0.0
            for i in range(0, len(data), chunk):
                count += len(rx.feed(data[i : i + chunk], now))
                now += 0.001
                count += len(rx.poll(now))
        else:
            for i in range(0, len(data), chunk):
                count += len(rx.feed(data[i : i + chunk]))
        best = min(best, time.perf_counter() - t0)
    return best, count


def report(name: str, n_bytes: int, seconds: float, events: int) -> None:
    rate = n_bytes / seconds
    print(f"{name:<44} {rate / 1e6:8.2f} MB/s {events / seconds:12,.0f} frames/s "
          f"{rate / LINE_RATE:8.0f}x line rate  ({n_bytes:,} B, {events:,} frame outcomes, {seconds * 1e3:.1f} ms)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--chunk", type=int, default=4096, help="bytes per receive_data call")
    args = parser.parse_args()
    rng = np.random.default_rng(20240601)

    random_bytes = rng.integers(0, 256, 4 * 1024 * 1024, dtype=np.uint8).tobytes()
    mixed = mixed_pc_stream(100_000, rng)
    states = state_stream(40_000)

    print(f"Python {sys.version.split()[0]}; line rate {LINE_RATE:.0f} B/s; chunk {args.chunk} B; best of {args.repeats}")
    s, n = run(Direction.PC_TO_DSP, random_bytes, args.chunk, args.repeats)
    report("(a) 4 MB random bytes, DSP side", len(random_bytes), s, n)
    s, n = run(Direction.PC_TO_DSP, mixed, args.chunk, args.repeats)
    report("(b) valid mixed PC->DSP frames", len(mixed), s, n)
    s, n = run(Direction.DSP_TO_PC, states, args.chunk, args.repeats)
    report("(c) state frames (mask 0x7F), Bridge side", len(states), s, n)
    small = mixed[: len(mixed) // 10]
    s, n = run(Direction.PC_TO_DSP, small, 1, 1)
    report("(d) mixed frames, 1 byte per call", len(small), s, n)
    s, n = run(Direction.PC_TO_DSP, mixed, args.chunk, args.repeats, timed=True)
    report("(e) as (b), stamped + a poll per chunk", len(mixed), s, n)


if __name__ == "__main__":
    main()
