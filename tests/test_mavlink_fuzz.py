"""A fuzzer at every endpoint kind: tens of thousands of random and structured MAVLink 1 and 2 frames (every
message id the dialect knows, random and extreme field values, truncated, bit-flipped, badly signed) to a
``udpin:`` socket, the vehicle's own ``udp:`` socket, a ``tcpin:`` connection and a serial pseudo-terminal,
while a ground station watches. The simulator never stops, its memory does not grow from one burst to the
next, and a mission flies afterwards. Seeded: the same frames every run."""

from __future__ import annotations

import math
import os
import random
import socket

from mavlink_support import HOME, Gcs, running, wait_until, waypoint

from protocol.mavlink.authority import Authority
from protocol.mavlink.dialect import mavlink as mav
from sitl.core.vehicle import FlightPhase

A = mav.MAV_RESULT_ACCEPTED
_INTS = {"int8_t": (-2**7, 2**7 - 1), "uint8_t": (0, 2**8 - 1), "int16_t": (-2**15, 2**15 - 1),
         "uint16_t": (0, 2**16 - 1), "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1),
         "int64_t": (-2**63, 2**63 - 1), "uint64_t": (0, 2**64 - 1)}
_FLOATS = (math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -1.0, 1.0, 21196.0, 70000.0, 3e9)


def _value(rng: random.Random, kind: str):
    if kind in ("float", "double"):
        return rng.choice(_FLOATS) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6)
    if kind == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, 17)))
    lo, hi = _INTS[kind]
    return rng.choice((lo, hi, 0, 1)) if rng.random() < 0.5 else rng.randint(lo, hi)


def _structured(rng: random.Random, classes: list) -> bytes:
    """A valid frame of a random message with random fields (MAVLink 1 or 2; sometimes badly signed)."""
    cls = rng.choice(classes)
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    values = []
    for name in cls.fieldnames:
        kind, length = types[name], lengths[name]
        if length and kind != "char":
            values.append([_value(rng, kind) for _ in range(length)])
        elif name in ("target_system",):
            values.append(rng.choice((0, 1, 1, 2)))
        else:
            values.append(_value(rng, kind))
    sender = mav.MAVLink(None, srcSystem=rng.randrange(1, 255), srcComponent=rng.randrange(0, 256))
    sender.seq = rng.randrange(256)
    if rng.random() < 0.1:
        sender.signing.secret_key, sender.signing.sign_outgoing = rng.randbytes(32), True
        sender.signing.timestamp = rng.randrange(2**48)
    try:
        return bytes(cls(*values).pack(sender, force_mavlink1=cls.id < 256 and rng.random() < 0.3))
    except Exception:  # some random values do not pack: a random blob instead
        return rng.randbytes(rng.randrange(1, 64))


def _frames(rng: random.Random, n: int) -> list[bytes]:
    classes = sorted(mav.mavlink_map.values(), key=lambda c: c.id)
    out = []
    for i in range(n):
        kind = i % 5
        if kind == 0:
            out.append(rng.randbytes(rng.randrange(1, 300)))
        elif kind == 1:
            frame = _structured(rng, classes)
            out.append(frame[:rng.randrange(1, len(frame) + 1)])  # truncated
        elif kind == 2:
            frame = bytearray(_structured(rng, classes))
            frame[rng.randrange(len(frame))] ^= 1 + rng.randrange(255)  # bad CRC, header or payload
            out.append(bytes(frame))
        elif kind == 3:
            out.append(bytes([rng.choice((0xFD, 0xFE)), 255]) + rng.randbytes(rng.randrange(0, 40)))  # huge len
        else:
            out.append(_structured(rng, classes))
    return out


def _rss_kb() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024


def test_fuzzing_every_endpoint_kind_never_stops_the_vehicle():
    rng = random.Random(2026)
    target = Gcs.listening()  # the ground station the vehicle's udp: endpoint sends to
    master, slave = os.openpty()
    endpoints = ("udpin:127.0.0.1:0", f"udp:127.0.0.1:{target.port}", "tcpin:127.0.0.1:0",
                 f"{os.ttyname(slave)}:115200")
    # only system 255 (the ground station below; the fuzzers use 1..254) has authority: they get telemetry
    authority = Authority(system_ids=frozenset({255}))
    try:
        with running(endpoints=endpoints, speedup=50, authority=authority) as sim:
            udp_port, vehicle_udp, tcp_port = sim.port(0), tuple(sim.transport.bound[1]), sim.port(2)
            fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            fuzz.bind(("127.0.0.1", 0))
            stream = socket.create_connection(("127.0.0.1", tcp_port), timeout=5)
            stream.setblocking(False)
            os.set_blocking(master, False)

            def drain() -> None:  # keep the vehicle's answers from filling the pty and the connection
                for read in (lambda: os.read(master, 65536), lambda: stream.recv(65536)):
                    try:
                        read()
                    except OSError:
                        pass

            def burst(n: int) -> None:
                for i, frame in enumerate(_frames(rng, n)):
                    where = i % 4
                    try:
                        if where == 0:
                            fuzz.sendto(frame, ("127.0.0.1", udp_port))
                        elif where == 1:
                            fuzz.sendto(frame, vehicle_udp)
                        elif where == 2:
                            stream.send(frame)
                        else:
                            os.write(master, frame)
                    except BlockingIOError:
                        drain()
                    if i % 200 == 0:
                        drain()

            burst(8000)  # warm-up: caches, decoders and the peer table at their bounds
            wait_until(lambda: sim.transport.stats.datagrams_in >= 3500, 30, what="the first burst read")
            before = _rss_kb()
            burst(12000)
            burst(12000)
            wait_until(lambda: sim.transport.stats.datagrams_in >= 15000, 30, what="the bursts read")
            grown_kb = _rss_kb() - before
            assert sim.thread.is_alive() and sim.error is None
            assert grown_kb < 20_000, f"memory grew by {grown_kb} kB over 24,000 frames"
            stats = sim.transport.endpoints[0].decoder.stats
            assert stats.bad + stats.unknown > 1000 and stats.messages > 1000
            assert sim.link(lambda link: link.refused) > 0  # fuzzed writes were refused, not executed

            # afterwards: the ground station with authority flies a mission
            gcs = Gcs(udp_port)
            gcs.connect()
            if sim.probe(lambda v: v.phase) is not FlightPhase.LANDED:  # the serial wire may have flown it
                gcs.command(mav.MAV_CMD_NAV_LAND)
                wait_until(lambda: sim.probe(lambda v: v.phase) is FlightPhase.LANDED, 60, what="landed")
            items = [waypoint(i, HOME, 4 * i, 0, 3) for i in range(3)]
            assert gcs.upload(items).type == mav.MAV_MISSION_ACCEPTED
            assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == A
            assert gcs.command(mav.MAV_CMD_MISSION_START).result == A
            wait_until(lambda: sim.link(lambda link: link.executor.state) == mav.MISSION_STATE_COMPLETE, 60,
                       what="the mission flown")
            gcs.close()
            fuzz.close()
            stream.close()
    finally:
        os.close(master)
        os.close(slave)
        target.close()
