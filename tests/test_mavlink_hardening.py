"""Hardening of the MAVLink front-end: who may take a peer slot, what a silent or spoofed sender can make the
vehicle send, what listens where, TCP connection bursts. In-process with an injected clock where the behaviour
allows; real sockets on 127.0.0.1 for the bindings and the TCP listener."""

from __future__ import annotations

import socket

from mavlink_support import HOME, Gcs, Harness, running, wait_until, waypoint

from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.endpoints import parse_endpoint
from protocol.mavlink.flavour import PX4
from protocol.mavlink.io_channels import MAX_TCP_PEERS, Peer
from protocol.mavlink.peers import MAX_PEERS, STREAM_GRACE_S
from protocol.mavlink.transport import SILENT_BUDGET, MavlinkTransport
from protocol.mavlink.vehicle_link import VehicleLink
from sitl.runtime.config import Config
from sitl.runtime.simulation import build_vehicle

A = mav.MAV_RESULT_ACCEPTED


def _heartbeat():
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def test_spoofed_heartbeats_during_an_upload_never_evict_the_uploader():
    h = Harness()
    items = [waypoint(i, HOME, 3 * i, 0, 5) for i in range(30)]
    h.send(mav.MAVLink_mission_count_message(1, 1, len(items), 0))
    spoofed = 0
    ack = None
    for _ in range(200):
        for _ in range(4):  # 100 spoofed senders over the upload, each a new "ground station"
            if spoofed < 100:
                h.send(_heartbeat(), peer=f"spoof{spoofed}")
                spoofed += 1
        acks = h.take("MISSION_ACK")
        if acks:
            ack = acks[-1]
            break
        requests = h.take("MISSION_REQUEST_INT")
        assert requests, "the upload stalled"
        h.send(items[requests[-1].seq])
    assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED
    assert len(h.link.missions.items) == 30 and "gcs" in h.link.peers
    assert len(h.link.peers) <= MAX_PEERS and h.link.peers.refused > 0


def test_a_dropped_peer_upload_is_cancelled_with_a_mission_ack():
    h = Harness()
    h.send(mav.MAVLink_mission_count_message(1, 1, 5, 0))
    assert h.take("MISSION_REQUEST_INT")
    h.link.remove_peer("gcs")
    h.collect()
    (ack,) = h.take("MISSION_ACK")
    assert ack.type == mav.MAV_MISSION_OPERATION_CANCELLED and (ack.target_system, ack.target_component) == (255, 190)
    assert h.link.missions.upload is None


def test_a_silent_peer_gets_answers_but_no_streams_after_the_grace():
    h = Harness()
    h.last_heartbeat = float("inf")  # this ground station never sends another heartbeat
    h.run_wall(1.0)
    assert any(m.get_type() == "ATTITUDE" for m in h.run_wall(1.0))
    got = h.run_wall(STREAM_GRACE_S)
    assert not any(m.get_type() in ("ATTITUDE", "HEARTBEAT") for m in h.run_wall(2.0))
    assert got  # streams went on until the grace ended
    assert h.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_ATTITUDE) == A  # answered all the same
    assert len(h.take("ATTITUDE")) == 1
    h.send(_heartbeat())
    assert any(m.get_type() == "ATTITUDE" for m in h.run_wall(1.0))  # a heartbeat brings the streams back


class _FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_silent_requester_is_sent_at_most_its_byte_budget():
    """SET_MESSAGE_INTERVAL at 100 Hz for everything and PARAM_REQUEST_LIST at 20 Hz, from a peer that never
    sends a heartbeat: the transport
    (its link and encoders, no sockets) sends it at most SILENT_BUDGET, and nothing streamed after the grace."""
    clock = _FakeClock()
    transport = MavlinkTransport([parse_endpoint("udpin:127.0.0.1:0")], PX4, clock=clock)
    vehicle = build_vehicle(Config(), home=HOME)
    transport.link = VehicleLink(vehicle, PX4, clock())
    attacker = Peer(0, "udp", ("127.0.0.1", 40000))
    sent: list[int] = []
    request = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 10_000, 0, 0, 0, 0, 0)
    params = mav.MAVLink_param_request_list_message(1, 1)
    for step in range(1200):  # 60 s of wall clock at 20 Hz
        clock.now = step * 0.05
        for msg_id in (0, 1, 24, 30, 32, 33, 74, 147, 242, 245, 36, 42):
            request.param1 = msg_id
            transport.link.receive(attacker, request, clock.now)
        transport.link.receive(attacker, params, clock.now)  # each answered by every PARAM_VALUE
        transport.link.before_step(clock.now)
        vehicle.step()
        transport.link.after_step(vehicle.take_events(), clock.now)
        transport._flush()
        while transport.io._outbox:
            frames = transport.io._outbox.popleft()
            sent.append(sum(len(f) for f in frames.get(attacker, [])))
    rate, burst = SILENT_BUDGET
    per_second = [sum(sent[i:i + 20]) for i in range(0, len(sent), 20)]
    assert max(per_second) <= rate + burst and sum(per_second[10:]) <= rate * 50 + burst
    assert transport.budget_drops > 0
    transport.io.stop()


def test_udp_endpoints_listen_on_loopback_only():
    gcs = Gcs.listening()
    with running(endpoints=(f"udp:127.0.0.1:{gcs.port}", "udpin:127.0.0.1:0")) as sim:
        assert sim.transport.bound[0][0] == "127.0.0.1"  # the udp: socket: the interface reaching its target
        assert sim.transport.bound[1][0] == "127.0.0.1"
        assert gcs.recv("HEARTBEAT", timeout=5) is not None
    gcs.close()


def test_a_burst_of_tcp_connections_is_accepted_and_bounded():
    with running(endpoints=("tcpin:127.0.0.1:0", "udpin:127.0.0.1:0")) as sim:
        port = sim.port(0)
        socks = []
        for _ in range(MAX_TCP_PEERS + 40):
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            socks.append(s)
        wait_until(lambda: sim.transport.stats.refused_connections >= 40, 10, what="the connections beyond the bound")
        assert sim.link(lambda link: sum(getattr(p, "kind", "") == "tcp" for p in link.peers)) == MAX_TCP_PEERS
        gcs = Gcs(sim.port(1))
        gcs.connect()
        assert gcs.command(mav.MAV_CMD_GET_HOME_POSITION).result == A
        for s in socks:
            s.close()
        gcs.close()
