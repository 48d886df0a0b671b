"""Hardening of the MAVLink front-end: who may take a peer slot, what a silent or spoofed sender can make the
vehicle send, what listens where, TCP connection bursts. In-process with an injected clock where the behaviour
allows; real sockets on 127.0.0.1 for the bindings and the TCP listener."""

from __future__ import annotations

import hashlib
import socket

import pytest

from mavlink_support import HOME, NAN, Gcs, Harness, running, wait_until, waypoint

from protocol.mavlink.authority import Authority, parse_gcs_address
from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.endpoints import parse_endpoint
from protocol.mavlink.flavour import PX4
from protocol.mavlink.io_channels import MAX_INBOX, MAX_TCP_PEERS, Gone, Peer
from protocol.mavlink.io_loop import IoLoop
from protocol.mavlink.peers import MAX_PEERS, STREAM_GRACE_S
from protocol.mavlink.signing import Signing, SigningParser, signing_timestamp
from protocol.mavlink.codec import Decoder
from protocol.mavlink.transport import SILENT_BUDGET, MavlinkTransport, code_version_hash
from protocol.mavlink.vehicle_link import VehicleLink
from sitl.core.vehicle import FlightPhase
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


# -- command authority: signing ------------------------------------------------------------------------------------
KEY = hashlib.sha256(b"hero passphrase").digest()


def _signed_harness(**kw) -> Harness:
    return Harness(authority=Authority(Signing(KEY, frozenset({0}))), **kw)


def _sign(h: Harness, key: bytes = KEY) -> None:
    s = h.gcs.signing
    s.secret_key, s.sign_outgoing, s.link_id = key, True, 1
    s.timestamp = signing_timestamp(h.epoch + h.now)


def test_with_a_key_unsigned_and_badly_signed_frames_have_no_authority():
    h = _signed_harness()
    assert any(m.get_type() == "HEARTBEAT" for m in h.run_wall(1.5))  # telemetry all the same
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_DENIED
    assert any("unsigned" in t.text for t in h.take("STATUSTEXT"))
    h.send(mav.MAVLink_param_set_message(1, 1, b"HERO_CLIMB", 0.9, mav.MAV_PARAM_TYPE_REAL32))
    (error,) = h.take("PARAM_ERROR")
    assert error.error == mav.MAV_PARAM_ERROR_PERMISSION_DENIED and error.param_id == "HERO_CLIMB"
    h.send(mav.MAVLink_mission_count_message(1, 1, 3, 0))
    assert h.take("MISSION_ACK")[-1].type == mav.MAV_MISSION_DENIED
    h.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
    assert h.take("MISSION_COUNT")  # reading is allowed
    _sign(h, hashlib.sha256(b"another key").digest())
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_DENIED
    assert h.rx.stats.bad_signature > 0 and h.rx.stats.unsigned > 0
    _sign(h)
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A and h.vehicle.armed
    assert h.link.refused >= 4 and not h.vehicle.phase is FlightPhase.FLYING


def test_replies_are_signed_and_replays_refused():
    h = _signed_harness()
    _sign(h)
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    checker = SigningParser(None)
    checker.signing.secret_key = KEY
    checker.robust_parsing = True
    frames = [f for f in h.frames if f[0] == 0xFD]
    assert frames and all(f[2] & mav.MAVLINK_IFLAG_SIGNED for f in frames)
    got = [m for f in frames for m in (checker.parse_buffer(f) or [])]
    assert got and all(m._signed for m in got)
    # the same signed frame again (a replay): its timestamp is not newer, so it has no authority
    disarm = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    frame = disarm.pack(h.gcs)
    for m in h.rx.datagram(frame):
        h.link.receive(h.peer, m, h.now)
    h.collect()
    assert h.take("COMMAND_ACK")[-1].result == A and not h.vehicle.armed
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    for m in h.rx.datagram(frame):  # replayed
        h.link.receive(h.peer, m, h.now)
    h.collect()
    assert h.take("COMMAND_ACK")[-1].result == mav.MAV_RESULT_DENIED and h.vehicle.armed


def test_a_forged_future_timestamp_does_not_lock_out_the_ground_station():
    h = _signed_harness()
    _sign(h)
    forged = bytearray(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(h.gcs))
    forged[-12:-6] = (2**47).to_bytes(6, "little")  # far future, and the signature no longer matches
    for m in h.rx.datagram(bytes(forged)):
        h.link.receive(h.peer, m, h.now)
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A


def test_setup_signing_only_over_a_trusted_link():
    h = Harness(authority=Authority(Signing(None, frozenset({0}))))
    setup = mav.MAVLink_setup_signing_message(1, 1, list(KEY), signing_timestamp(h.epoch))
    h.send(setup, peer=Peer(1, "udp", ("127.0.0.1", 5000)))  # endpoint 1: not trusted
    assert not h.link.authority.signing.enabled
    h.send(setup, peer=Peer(0, "udp", ("127.0.0.1", 5001)))
    assert h.link.authority.signing.key == KEY
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_DENIED  # now unsigned is refused
    _sign(h)
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A


# -- command authority: the allow-list -------------------------------------------------------------------------------
def test_only_allowed_ground_stations_command_and_force_disarm():
    allowed = Peer(0, "udp", ("127.0.0.1", 14550))
    stranger = Peer(0, "udp", ("127.0.0.1", 14551))
    h = Harness(authority=Authority(addresses=(parse_gcs_address("127.0.0.1:14550"),)), peer=allowed)
    h.takeoff_to_hold()
    h.peer = stranger
    h.send(_heartbeat())
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == mav.MAV_RESULT_DENIED
    assert h.vehicle.phase is FlightPhase.FLYING
    h.send(mav.MAVLink_param_set_message(1, 1, b"HERO_CLIMB", 0.9, mav.MAV_PARAM_TYPE_REAL32))
    assert h.take("PARAM_ERROR") and h.vehicle.guidance.climb_rate_mm_s != 900
    h.peer = allowed
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0) == mav.MAV_RESULT_DENIED  # no magic: refused
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == A and not h.vehicle.armed
    by_id = Harness(authority=Authority(system_ids=frozenset({254})))
    assert by_id.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_DENIED  # the harness is 255


# -- interoperability -----------------------------------------------------------------------------------------------
def test_system_time_altitude_and_the_version_hash():
    h = Harness(flavour="ardupilot")
    h.link.telemetry.unix_offset_s = 1.7e9
    got = {m.get_type(): m for m in h.run_wall(2.0)}
    assert got["SYSTEM_TIME"].time_unix_usec == pytest.approx((1.7e9 + h.now) * 1e6, abs=2e6)
    assert got["SYSTEM_TIME"].time_boot_ms > 0
    alt = got["ALTITUDE"]
    assert alt.altitude_amsl == pytest.approx(HOME.alt_m, abs=0.1) and alt.altitude_relative == pytest.approx(0, abs=0.1)
    status = got["SYS_STATUS"]
    assert status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_GEOFENCE  # no false "fence breach"
    assert not status.onboard_control_sensors_present & mav.MAV_SYS_STATUS_GEOFENCE
    version = code_version_hash()
    assert len(version) == 8 and any(version)
    versioned = Harness(flavour="px4")
    versioned.link.telemetry.version_hash = list(version)
    assert versioned.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == A
    assert bytes(versioned.take("AUTOPILOT_VERSION")[0].flight_custom_version) == version


@pytest.mark.parametrize("flavour, name, scale", [("px4", "RTL_RETURN_ALT", 1.0), ("ardupilot", "RTL_ALT", 100.0)])
def test_rtl_climbs_to_the_return_altitude_first(flavour, name, scale):
    h = Harness(flavour=flavour)
    h.takeoff_to_hold()
    assert h.command(mav.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, *geo_deg(HOME, 12, 0), HOME.alt_m + 3) == A
    h.run_until(lambda: h.vehicle.position_mm[0] > 11_000, 4000)
    table = h.link.params
    d = table.defs[table.index[name]]
    h.send(mav.MAVLink_param_set_message(1, 1, name.encode(), table.encode(d, 8.0 * scale), d.type))
    assert table.decode(d, h.take("PARAM_VALUE")[0].param_value) == pytest.approx(8.0 * scale)
    assert h.command(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH) == A
    track = []
    h.run_until(lambda: track.append(h.vehicle.position_mm) or h.vehicle.phase is FlightPhase.LANDED, 20_000)
    top = max(range(len(track)), key=lambda i: track[i][2])
    assert track[top][2] == pytest.approx(8000, abs=400)
    assert track[top][0] > 10_000  # it climbed before flying home ...
    assert abs(track[-1][0]) < 1000 and abs(track[-1][1]) < 1000  # ... and landed there


def test_a_mavlink1_peer_is_answered_in_mavlink1():
    clock = _FakeClock()
    transport = MavlinkTransport([parse_endpoint("udpin:127.0.0.1:0")], PX4, clock=clock)
    transport.link = VehicleLink(build_vehicle(Config(), home=HOME), PX4, clock())
    old = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0).pack(
        old, force_mavlink1=True)
    assert frame[0] == 0xFE
    peer = Peer(0, "udp", ("127.0.0.1", 40001))
    (msg,) = Decoder().datagram(frame)
    transport.link.receive(peer, msg, 0.0)
    transport.link.receive(peer, Decoder().datagram(mav.MAVLink_command_long_message(
        1, 1, mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 0, 0, 0, 0, 0, 0, 0).pack(old, force_mavlink1=True))[0], 0.0)
    transport._flush()
    frames = transport.io._outbox.popleft()[peer]
    assert frames and all(f[0] == 0xFE for f in frames)  # COMMAND_ACKs, AUTOPILOT_VERSION; PROTOCOL_VERSION (300) cannot
    kinds = [m.get_type() for f in frames for m in Decoder().datagram(f)]
    assert kinds.count("COMMAND_ACK") == 2 and "AUTOPILOT_VERSION" in kinds
    transport.io.stop()


def geo_deg(home, north_m, east_m):
    lat, lon = home.to_geographic(north_m * 1e3, -east_m * 1e3)
    return lat, lon


# -- the IO thread ---------------------------------------------------------------------------------------------------
def test_the_inbox_is_bounded_dropping_the_oldest():
    io = IoLoop([parse_endpoint("udpin:127.0.0.1:0")], lambda: None)
    for i in range(MAX_INBOX + 5):
        io._put(Gone(Peer(0, "udp", ("127.0.0.1", i))))
    assert len(io.inbox) == MAX_INBOX and io.stats.dropped_in == 5
    assert io.inbox[0].peer.address == ("127.0.0.1", 5)  # the five oldest went
    io.stop()  # never started: closes what it has


def test_an_unreachable_tcp_server_does_not_stall_the_other_endpoints():
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    port = closed.getsockname()[1]
    closed.close()  # nothing listens there: every connect is refused, and retried
    with running(endpoints=(f"tcp:127.0.0.1:{port}", "udpin:127.0.0.1:0")) as sim:
        gcs = Gcs(sim.port(1))
        gcs.connect()
        for _ in range(5):
            assert gcs.command(mav.MAV_CMD_GET_HOME_POSITION).result == A
        assert sim.transport.endpoints[0].warned  # the failure was told once
        server = socket.socket()
        server.bind(("127.0.0.1", port))
        server.listen(1)
        server.settimeout(10)
        conn, _ = server.accept()  # the retry connects as soon as the server is there
        conn.settimeout(5)
        assert Decoder().stream(conn.recv(4096)) or Decoder().stream(conn.recv(4096))
        conn.close()
        server.close()
        gcs.close()


def test_stop_closes_every_socket_once_the_thread_has_ended():
    io = IoLoop([parse_endpoint("udpin:127.0.0.1:0"), parse_endpoint("tcpin:127.0.0.1:0")], lambda: None)
    io.open()
    socks = [ep.sock for ep in io.endpoints]
    io.stop()
    assert all(s.fileno() == -1 for s in socks) and all(ep.sock is None for ep in io.endpoints)
