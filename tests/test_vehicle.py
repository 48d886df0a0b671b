"""The DSP's logic through the vehicle object's API: ports, buffer, flow control,
hover, take-off and landing, refusals -- for both airframes."""

import math
from dataclasses import replace

import pytest

from conftest import HOME, make_vehicle, run_until
from sitl.runtime.config import Config
from sitl.core.errors import DspError
from sitl.core.events import FlowControlChanged, PhaseChanged, WaypointReached, WaypointsCleared
from sitl.core.vehicle import FlightPhase, Waypoint
from protocol.dsp.virtual_ports import (PORT_LANDING, PORT_STATE_MASK, PORT_TAKEOFF, PORT_WAYPOINT_SPEED,
                                        VirtualPorts)


def position(vehicle):
    return vehicle.airframe.outputs()[:3]


def refused(code, call, *args):
    with pytest.raises(DspError) as info:
        call(*args)
    assert info.value.code == code
    return info.value


@pytest.mark.parametrize("model", ["marvin", "primitive"])
def test_full_mission_through_the_api(model):
    v = make_vehicle(model)
    assert v.phase is FlightPhase.LANDED and not v.flying and v.may_send
    # waypoints may wait in the buffer on the ground
    square = [(4000, 0), (4000, 4000), (0, 4000), (0, 0)]
    pending = [Waypoint(x, y, 3000, 0.0) for x, y in square]
    v.push_waypoint(pending.pop(0))
    assert v.queued == 1 and v.active is None
    assert VirtualPorts(v).write(PORT_TAKEOFF, 1, 16) == 1
    assert VirtualPorts(v).read(PORT_TAKEOFF) == 1 and not v.flying
    events = run_until(v, lambda v: v.flying, 30)
    assert PhaseChanged(events[-1].time_ms, "taking_off", "flying") in events
    assert VirtualPorts(v).read(PORT_TAKEOFF) == 0
    assert abs(position(v)[2] - 3000) <= v.guidance.tolerance_z_mm
    # feed the rest of the square respecting flow control
    reached = []
    while len(reached) < len(square):
        if pending and v.may_send:
            v.push_waypoint(pending.pop(0))
        v.step()
        reached += [e.seq for e in v.take_events() if isinstance(e, WaypointReached)]
        assert v.time_s < 200
    assert reached == [0, 1, 2, 3] and v.waypoint_reached
    x, y, z = position(v)
    assert math.hypot(x, y) < 600 and abs(z - 3000) < 300


@pytest.mark.parametrize("model", ["marvin", "primitive"])
def test_hover_holds_position_and_keeps_the_waypoints(model):
    v = make_vehicle(model)
    v.take_off()
    run_until(v, lambda v: v.flying, 30)
    v.push_waypoint(Waypoint(8000, 0, 3000, 0.0))
    v.push_waypoint(Waypoint(8000, 8000, 3000, 0.0))
    run_until(v, lambda v: position(v)[0] > 2000, 30)
    v.set_hover(True)
    run_until(v, lambda v: math.hypot(*v.airframe.outputs()[3:5]) < 50, 10)  # settle
    x0, y0, z0 = position(v)
    worst = 0.0
    for _ in range(200):  # 10 s
        v.step()
        x, y, z = position(v)
        worst = max(worst, math.dist((x, y, z), (x0, y0, z0)))
    assert worst < 500
    assert v.active is not None and v.queued == 1  # kept, and none taken while hovering
    assert v.dsp_state().hover
    v.set_hover(False)
    events = run_until(v, lambda v: v.waypoint_reached, 60)
    assert [e.seq for e in events if isinstance(e, WaypointReached)] == [0, 1]


def test_flow_control_follows_the_buffer_and_refuses_when_full():
    v = make_vehicle(capacity=3)
    for k in range(3):
        v.push_waypoint(Waypoint(5000 + 1000 * k, 0, 3000, 0.0))
    assert not v.may_send and v.queued == 3
    assert FlowControlChanged(0, False) in v.take_events()
    err = refused(7, v.push_waypoint, Waypoint(9000, 0, 3000, 0.0))
    assert err.detail == 0 and v.queued == 3
    v.take_off()
    events = run_until(v, lambda v: v.may_send, 60)  # one taken from the buffer after take-off
    assert events[-1] == FlowControlChanged(v.dsp_time_ms - 50, True)
    assert [w.seq for w in v.buffer] == [1, 2] and v.active.seq == 0


@pytest.mark.parametrize("model", ["marvin", "primitive"])
def test_clear_drops_queued_and_active_and_landing_drops_the_rest(model):
    v = make_vehicle(model)
    v.take_off()
    run_until(v, lambda v: v.flying, 30)
    for k in range(3):
        v.push_waypoint(Waypoint(5000, 1000 * k, 3000, 0.0))
    run_until(v, lambda v: v.active is not None, 1)
    assert v.clear_waypoints() == 3
    assert v.active is None and v.queued == 0 and not v.waypoint_reached
    assert any(isinstance(e, WaypointsCleared) and e.count == 3 for e in v.take_events())
    v.push_waypoint(Waypoint(5000, 0, 3000, 0.0))
    v.push_waypoint(Waypoint(6000, 0, 3000, 0.0))
    assert VirtualPorts(v).write(PORT_LANDING, 1, 16) == 1
    assert v.queued == 0 and v.active is None and v.flying
    run_until(v, lambda v: not v.flying, 40)
    assert v.phase is FlightPhase.LANDED and position(v)[2] == 0.0 and not v.armed
    assert VirtualPorts(v).read(PORT_LANDING) == 0


def test_every_refusal_has_its_error_code_and_changes_nothing():
    v = make_vehicle()
    ports = VirtualPorts(v)
    assert refused(5, ports.write, 12345, 1, 16).detail == 12345
    assert refused(5, ports.read, 9).detail == 9
    assert refused(6, ports.write, PORT_STATE_MASK, 0x0100, 16).detail == PORT_STATE_MASK
    assert ports.state_mask == 0x7F
    assert ports.write(PORT_STATE_MASK, 0x00FF, 16) == 0x00FF  # bit 7, the health group, is valid
    ports.write(PORT_STATE_MASK, 0x7F, 16)
    assert refused(6, ports.write, PORT_WAYPOINT_SPEED, 0, 32).detail == PORT_WAYPOINT_SPEED
    assert refused(6, ports.write, PORT_WAYPOINT_SPEED, 1500, 16).detail == PORT_WAYPOINT_SPEED
    assert refused(6, ports.write, PORT_TAKEOFF, 2, 16).detail == PORT_TAKEOFF
    assert v.waypoint_speed_mm_s == 1000 and v.phase is FlightPhase.LANDED
    assert ports.write(PORT_TAKEOFF, 0, 16) == 0 and v.phase is FlightPhase.LANDED  # 0 changes nothing
    refused(9, v.land)
    for bad in (Waypoint(math.nan, 0, 1000), Waypoint(0, 0, -1), Waypoint(0, 0, 2e6),
                Waypoint(3e7, 0, 1000), Waypoint(0, 0, 1000, math.inf)):
        refused(10, v.push_waypoint, bad)
    refused(10, v.geo_waypoint, 900_000_001, 0, 1000, 0.0)
    refused(10, v.geo_waypoint, 374106000, -60023000, 1000, math.nan)
    assert v.queued == 0
    v.take_off()
    refused(8, v.take_off)
    assert refused(8, ports.write, PORT_TAKEOFF, 1, 16).detail == PORT_TAKEOFF


def test_the_waypoint_speed_in_force_applies_to_the_waypoint_flown_now():
    v = make_vehicle()
    v.take_off()
    run_until(v, lambda v: v.flying, 30)
    VirtualPorts(v).write(PORT_WAYPOINT_SPEED, 300, 32)
    v.push_waypoint(Waypoint(20_000, 0, 3000, 0.0))
    run_until(v, lambda v: position(v)[0] > 1000, 30)
    VirtualPorts(v).write(PORT_WAYPOINT_SPEED, 1500, 32)  # changes the active waypoint's speed
    run_until(v, lambda v: position(v)[0] > 6000, 30)
    assert v.airframe.outputs()[3] == pytest.approx(1500, abs=150)


def test_a_speed_bound_to_a_waypoint_wins_over_the_port():
    v = make_vehicle()
    v.take_off()
    run_until(v, lambda v: v.flying, 30)
    v.push_waypoint(Waypoint(20_000, 0, 3000, 0.0, speed_mm_s=600))
    VirtualPorts(v).write(PORT_WAYPOINT_SPEED, 1800, 32)
    run_until(v, lambda v: position(v)[0] > 5000, 40)
    speeds = []  # over 2 s: it flies on a GPS-fed estimate, so the speed jitters about its mean
    for _ in range(40):
        v.step()
        speeds.append(v.airframe.outputs()[3])
    assert sum(speeds) / len(speeds) == pytest.approx(600, abs=60)


def test_dsp_state_is_in_the_protocols_units():
    v = make_vehicle(capacity=4)
    v.take_off()
    run_until(v, lambda v: v.flying, 30)
    v.push_waypoint(Waypoint(3000, -2000, 3000, math.pi / 2 * 4096 / (2 * math.pi)))
    run_until(v, lambda v: v.waypoint_reached, 60)
    s = v.dsp_state()
    x, y, z = v.airframe.estimated_outputs()[:3]  # the state reported is the vehicle's estimate
    lat, lon = HOME.to_geographic(x, y)
    assert (s.lat_e7, s.lon_e7, s.alt_mm) == (round(lat * 1e7), round(lon * 1e7), round(z))
    assert s.lon_e7 > round(HOME.lon_deg * 1e7)  # y West negative -> east of home
    assert s.yaw_rad == pytest.approx(math.pi / 2, abs=0.1)
    assert s.flying and s.waypoint_reached and s.capacity == 4 and s.queued == 0
    assert s.dsp_time_ms == v.steps * 50 and s.rotor_rpm == pytest.approx(1120, abs=5)


def test_force_disarm_in_the_air_stops_the_motors():
    v = make_vehicle()
    v.take_off()
    run_until(v, lambda v: v.flying, 30)
    refused(9, v.disarm)
    v.disarm(force=True)
    run_until(v, lambda v: v.phase is FlightPhase.LANDED, 10)
    assert not v.armed and position(v)[2] == 0.0


def test_landing_ends_a_hover():
    v = make_vehicle()
    v.set_hover(True)  # on the ground: the flag is kept, nothing moves
    v.take_off()
    assert not v.hover
    run_until(v, lambda v: v.flying, 30)
    v.set_hover(True)
    v.land()
    assert not v.hover and not v.dsp_state().hover
    run_until(v, lambda v: v.phase is FlightPhase.LANDED, 40)


def test_retune_in_flight_keeps_every_accepted_waypoint():
    v = make_vehicle(capacity=4)
    for k in range(3):
        v.push_waypoint(Waypoint(5000 + 1000 * k, 0, 3000, 0.0))
    v.take_events()
    v.retune(buffer_capacity=2)
    assert v.queued == 3 and not v.may_send  # nothing dropped; flow control off until it drains
    assert FlowControlChanged(0, False) in v.take_events()
    refused(7, v.push_waypoint, Waypoint(0, 0, 3000, 0.0))
    v.retune(envelope=replace(v.envelope, cruise_speed_mm_s=500.0), servo_alpha=1.0)
    assert v.airframe.guidance.envelope.cruise_speed_mm_s == 500.0 and v.airframe.plant.params.servo_alpha == 1.0
    with pytest.raises(ValueError, match="buffer_capacity"):
        v.retune(buffer_capacity=0)
    assert v.capacity == 2
    with pytest.raises(ValueError, match="no servo lag"):
        make_vehicle("primitive").retune(servo_alpha=0.5)


def test_the_reported_state_is_the_estimate_and_reading_it_draws_nothing():
    config = Config().override("sensors", gps_position_noise_mm=300.0, height_noise_mm=100.0)
    a, b = make_vehicle(config=config), make_vehicle(config=config)
    a.take_off()
    b.take_off()
    differs = 0
    for _ in range(100):
        a.step()
        b.step()
        first = b.dsp_state()
        assert b.dsp_state() == first  # reading twice draws nothing new
        if a.steps % 3 == 0:
            assert a.dsp_state() == first  # a reader that skips steps sees the same state
        believed = b.airframe.estimated_outputs()
        assert first.alt_mm == round(believed[2])
        differs += round(b.airframe.outputs()[2]) != first.alt_mm
    assert differs > 50  # the truth is not what is reported


def test_a_waypoint_that_arrives_during_the_leg_lets_the_vehicle_fly_through():
    v = make_vehicle(capacity=1)
    v.take_off()
    run_until(v, lambda v: v.flying, 30)
    line = [Waypoint(4000.0 * k, 0, 3000, 0.0) for k in (1, 2, 3, 4)]
    v.push_waypoint(line.pop(0))
    slowest_between = math.inf
    while not v.waypoint_reached:
        if line and v.may_send:  # one at a time, as a slow Bridge would
            v.push_waypoint(line.pop(0))
        v.step()
        x, vx = v.airframe.outputs()[0], v.airframe.outputs()[3]
        if 5000 < x < 14000:  # past the first waypoint, before the last leg's braking
            slowest_between = min(slowest_between, vx)
        assert v.time_s < 80
    assert slowest_between > 700  # it did not stop at the waypoints at 4, 8 and 12 m


def test_a_retune_is_an_event_naming_what_changed():
    from sitl.core.events import Retuned

    v = make_vehicle()
    v.take_events()
    v.retune(buffer_capacity=v.config.buffer_capacity)  # the same value: nothing changed, nothing said
    assert not [e for e in v.take_events() if isinstance(e, Retuned)]
    v.retune(buffer_capacity=4, guidance=replace(v.guidance, tolerance_xy_mm=1234.0), servo_alpha=0.4)
    (e,) = [e for e in v.take_events() if isinstance(e, Retuned)]
    assert "buffer_capacity 16 -> 4" in e.text and "tolerance_xy_mm" in e.text and "-> 1234" in e.text
    assert "servo_alpha 0.5 -> 0.4" in e.text and e.time_ms == v.dsp_time_ms
