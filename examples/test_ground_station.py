"""A ground-software test against a simulated HERO, with hero-sitl's pytest fixtures.

    pip install hero-sitl && pytest test_ground_station.py

``sitl_mavlink`` and ``sitl_dsp`` are simulators started for the test (free
ports, reported on ``.link``) and stopped after it; a failing test keeps
their recordings in sitl-recordings/.
"""

import time

from pymavlink import mavutil

from protocol.dsp import messages as m
from protocol.dsp.bridge import BridgeClient

mav = mavutil.mavlink


def receive(gcs, kind, timeout=60.0, cond=lambda msg: True):
    """The next ``kind`` message satisfying ``cond`` (the vehicle answers peers that send heartbeats)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        gcs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = gcs.recv_match(type=kind, blocking=True, timeout=0.5)
        if msg is not None and cond(msg):
            return msg
    raise AssertionError(f"no {kind} within {timeout:g} s")


def upload(gcs, items):
    """The mission protocol: MISSION_COUNT, then each MISSION_ITEM_INT the vehicle asks for."""
    gcs.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
    while True:
        msg = receive(gcs, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=10)
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        gcs.mav.send(items[msg.seq])


def test_a_three_item_mission_over_mavlink_and_a_take_off_over_the_dsp_link(sitl_mavlink, sitl_dsp):
    # MAVLink: take off, two waypoints, flown to the end
    gcs = mavutil.mavlink_connection(sitl_mavlink.link.mavlink_url, source_system=255, source_component=190)
    home = receive(gcs, "HOME_POSITION")
    north = 5 / 111_320 * 1e7  # 5 m in 1e-7 degrees of latitude

    def item(seq, command, lat, lon, alt):
        return mav.MAVLink_mission_item_int_message(1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command,
                                                    0, 1, 0, 0, 0, float("nan"), lat, lon, alt)

    mission = [item(0, mav.MAV_CMD_NAV_TAKEOFF, home.latitude, home.longitude, 4.0),
               item(1, mav.MAV_CMD_NAV_WAYPOINT, int(home.latitude + north), home.longitude, 4.0),
               item(2, mav.MAV_CMD_NAV_WAYPOINT, int(home.latitude + 2 * north), home.longitude, 5.0)]
    assert upload(gcs, mission) == mav.MAV_MISSION_ACCEPTED
    for command in (mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_MISSION_START):
        gcs.mav.command_long_send(1, 1, command, 0, 1 if command == mav.MAV_CMD_COMPONENT_ARM_DISARM else 0,
                                  0, 0, 0, 0, 0, 0)
        ack = receive(gcs, "COMMAND_ACK", timeout=10, cond=lambda a: a.command == command)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
    receive(gcs, "MISSION_ITEM_REACHED", timeout=120, cond=lambda r: r.seq == 2)
    gcs.close()

    # DSP link: state stream with the status group, take off, wait until flying
    bridge = BridgeClient.open(sitl_dsp.link.dsp_port)
    try:
        assert isinstance(bridge.request(m.WritePort16(10000, 0x41)), m.Ack)  # position + status
        assert isinstance(bridge.request(m.StateTxOn()), m.Ack)
        assert isinstance(bridge.request(m.WritePort16(10121, 1)), m.Ack)     # take off
        bridge.wait_for(lambda msg: isinstance(msg, m.StateReport) and msg.status.flying == 1, timeout=60,
                        what="flying")
    finally:
        bridge.close()
