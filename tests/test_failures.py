"""Failures injected through the core API, the failsafes that answer them, the crash, and how the DSP reports them."""

import io
import math
import re

import pytest

from conftest import step, step_until
from model.units import Home
from protocol.dsp import (CartesianWaypoint, ClearWaypoints, ErrorReport, Health, Hover, Ping, PingAck, ReadPort,
                          StateReport, StateTxOff, StateTxOn, WritePort16, WritePort32, encode)
from protocol.dsp.receiver import Direction, Receiver
from protocol.dsp.session import DspSession
from sitl.core.errors import DspError
from sitl.core.failsafe import FailsafeAction
from sitl.core.faults import Failure, FailureType, FailureUnit, HealthBit, UnsupportedFailure
from sitl.core.vehicle import FlightPhase
from sitl.runtime.clock import LockstepClock, PacedClock
from sitl.runtime.config import Config
from sitl.runtime.console import Console
from sitl.runtime.participant import Participant, UserError
from sitl.runtime.scenario import ActionError, Scenario, load_scenario, parse_action
from sitl.runtime.simulation import Simulation, build_vehicle

HOME = Home(37.4106, -6.0023, 0.0)
T = 0.05


def make(**failsafe):
    vehicle = build_vehicle(Config().override("failsafe", **failsafe), home=HOME)
    session = DspSession(vehicle)
    session.start()
    session.take_outgoing()
    return vehicle, session


def fly(vehicle, session, height_m=3.0):
    vehicle.take_off(height_m * 1000)
    return step_until(vehicle, session, lambda v: v.flying, 60)


def knock_over(vehicle):
    """Tilt the flown helicopter to 40 degrees of roll, past the 30-degree crash angle these tests set."""
    vehicle.airframe.plant.Bx = 4096 * 40 / 360


def errors(messages):
    return [(m.code, m.detail) for m in messages if isinstance(m, ErrorReport)]


# --------------------------------------------------------------------------- the failure vocabulary


def test_unsupported_combinations_are_refused_with_a_reason():
    with pytest.raises(UnsupportedFailure, match="engine cannot fail 'slow'"):
        Failure(FailureUnit.ENGINE, FailureType.SLOW)
    with pytest.raises(UnsupportedFailure, match="servos are 1..5"):
        Failure(FailureUnit.SERVO, FailureType.STUCK, 6)
    with pytest.raises(UnsupportedFailure, match="one instance"):
        Failure(FailureUnit.GPS, FailureType.OFF, 2)
    with pytest.raises(UnsupportedFailure, match="only a ground-link loss takes a duration"):
        Failure(FailureUnit.GPS, FailureType.OFF, duration_s=3.0)


def test_each_failure_has_its_health_bit():
    bits = {Failure(FailureUnit.GPS, FailureType.NOISY).bit: HealthBit.GPS,
            Failure(FailureUnit.ATTITUDE_SENSOR).bit: HealthBit.ATTITUDE_SENSOR,
            Failure(FailureUnit.ROTOR_SPEED_SENSOR).bit: HealthBit.ROTOR_SPEED_SENSOR,
            Failure(FailureUnit.SERVO, FailureType.STUCK, 1).bit: HealthBit.SERVO_COLLECTIVE,
            Failure(FailureUnit.SERVO, FailureType.SLOW, 2).bit: HealthBit.SERVO_CYCLIC_X,
            Failure(FailureUnit.SERVO, FailureType.SLOW, 3).bit: HealthBit.SERVO_CYCLIC_Y,
            Failure(FailureUnit.SERVO, FailureType.STUCK, 4).bit: HealthBit.TAIL_ROTOR,
            Failure(FailureUnit.SERVO, FailureType.STUCK, 5).bit: HealthBit.SERVO_THROTTLE,
            Failure(FailureUnit.ENGINE).bit: HealthBit.ENGINE,
            Failure(FailureUnit.GROUND_LINK).bit: HealthBit.GROUND_LINK}
    assert all(got == want for got, want in bits.items()) and len(bits) == 10
    assert [int(b) for b in HealthBit] == list(range(11))


# --------------------------------------------------------------------------- the console and scenario language


@pytest.mark.parametrize(("line", "argument"), [
    ("fail gps off", Failure(FailureUnit.GPS)),
    ("fail gps frozen", Failure(FailureUnit.GPS, FailureType.STUCK)),
    ("fail servo 2 stuck", Failure(FailureUnit.SERVO, FailureType.STUCK, 2)),
    ("fail servo 5 slow", Failure(FailureUnit.SERVO, FailureType.SLOW, 5)),
    ("fail engine", Failure(FailureUnit.ENGINE)),
    ("fail link 10", Failure(FailureUnit.GROUND_LINK, duration_s=10.0)),
    ("clear all", None),
    ("clear servo 3", (FailureUnit.SERVO, 3)),
    ("e 300 7", (300, 7)),
])
def test_console_lines_parse_to_typed_actions(line, argument):
    assert parse_action(line).argument == argument


@pytest.mark.parametrize(("line", "message"), [
    ("fail", "fail what"),
    ("fail gpz off", "unknown unit 'gpz'"),
    ("fail engine stuck", "engine cannot fail 'stuck'"),
    ("fail servo stuck", "servo needs its number"),
    ("fail servo 9 stuck", "servos are 1..5"),
    ("wind 6", "expected wind SPEED_M_S"),
    ("wind 6 270 stormy", "unknown turbulence 'stormy'"),
    ("wind -3 270", "speed_m_s must be 0..100"),
    ("gust 4", "expected gust"),
    ("e forty-two", "e CODE"),
    ("waypoint 1 2", "waypoint EAST_M"),
    ("jump", "unknown action 'jump'"),
])
def test_bad_console_lines_say_what_is_wrong(line, message):
    with pytest.raises(ActionError, match=message):
        parse_action(line)


def test_wind_line_sets_mean_and_turbulence():
    wind = parse_action("wind 6 270 moderate").argument
    assert (wind.speed_m_s, wind.from_deg, wind.turbulence) == (6.0, 270.0, "moderate")
    custom = parse_action("wind 2 -90 custom 1.5 40").argument
    assert (custom.from_deg, custom.sigma_m_s, custom.length_m) == (270.0, 1.5, 40.0)


def test_the_console_injects_through_the_core_api():
    vehicle = build_vehicle(Config(), home=HOME)
    err = io.StringIO()
    sim = Simulation(vehicle, LockstepClock(T), duration_s=0.5)
    console = Console(sim, io.StringIO("fail servo 2 stuck\nwind 6 270 moderate\nland\nbogus\n"), err)
    console.start()
    console._thread.join(5)
    sim.run()
    assert (FailureUnit.SERVO, 2) in vehicle.faults.active
    assert vehicle.wind.params.speed_m_s == 6.0 and vehicle.wind.params.turbulence == "moderate"
    lines = err.getvalue().splitlines()
    assert any("'bogus': unknown action" in line for line in lines)
    assert any("land: refused: landing refused" in line for line in lines)


def test_scenario_files_are_checked_with_the_event_named(tmp_path):
    def load(text):
        path = tmp_path / "s.toml"
        path.write_text(text)
        return load_scenario(path)

    assert len(load('[[event]]\ntime_s = 1\ndo = "fail gps off"\n').events) == 1
    with pytest.raises(UserError, match=r"event 2: 'fail warp': unknown unit"):
        load('[[event]]\ntime_s = 1\ndo = "take_off"\n[[event]]\ntime_s = 2\ndo = "fail warp"\n')
    with pytest.raises(UserError, match="time_s must be a number of seconds >= 0"):
        load('[[event]]\ntime_s = -1\ndo = "land"\n')
    with pytest.raises(UserError, match="needs exactly time_s"):
        load('[[event]]\nat = 1\ndo = "land"\n')
    with pytest.raises(UserError, match="unknown table"):
        load('[wind]\nspeed = 3\n')
    with pytest.raises(UserError, match="cannot read scenario"):
        load_scenario(tmp_path / "missing.toml")


class Trace(Participant):
    def __init__(self):
        self.rows = []

    def after_step(self, sim, events):
        v = sim.vehicle
        self.rows.append(v.airframe.outputs() + v.airframe.estimated_outputs() + (v.health_bits, int(v.failsafe)))


SCENARIO = [
    (0.0, "wind 5 270 moderate"), (0.0, "take_off"), (6.0, "waypoint 4 2 3"), (8.0, "gust 3 2 180"),
    (9.0, "fail gps noisy"), (11.0, "fail servo 3 slow"), (13.0, "clear all"), (14.0, "fail gps off"),
    (16.0, "clear gps"),
]


def _scenario_flight(clock):
    vehicle = build_vehicle(Config().override("sim", seed=11).override("sensors", gps_drift_mm_s=10.0), home=HOME)
    scenario = Scenario([(t, parse_action(line)) for t, line in SCENARIO])
    trace = Trace()
    Simulation(vehicle, clock, [scenario, trace], duration_s=20.0).run()
    assert scenario.done and not scenario.refusals
    return trace.rows


def test_a_scenario_replays_bit_for_bit_in_lockstep_and_at_a_speed_up():
    lockstep = _scenario_flight(LockstepClock(T))
    assert lockstep == _scenario_flight(LockstepClock(T))
    assert lockstep == _scenario_flight(PacedClock(T, 50.0))
    assert len(lockstep) == 400 and len({row[1] for row in lockstep}) > 100
    assert {row[-2] for row in lockstep} >= {0, 1 << HealthBit.GPS, (1 << HealthBit.GPS) | (1 << HealthBit.SERVO_CYCLIC_Y)}


def test_the_cli_runs_a_scenario_file(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "s.toml"
    path.write_text('[[event]]\ntime_s = 0\ndo = "take_off"\n[[event]]\ntime_s = 1\ndo = "fail engine"\n')
    out = subprocess.run([sys.executable, "-m", "sitl", "--scenario", str(path), "--speedup", "0",
                          "--duration", "20"], capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    assert re.search(r"s\.toml at 1\.00 s: fail engine", out.stderr)
    assert re.search(r"1\.0\d s: fault engine detected", out.stderr)
    assert re.search(r"failsafe engaged: landing \(flight-critical failure\)", out.stderr)
    bad = tmp_path / "bad.toml"
    bad.write_text('[[event]]\ntime_s = 0\ndo = "fly"\n')
    out = subprocess.run([sys.executable, "-m", "sitl", "--scenario", str(bad)],
                         capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "unknown action 'fly'" in out.stderr


# --------------------------------------------------------------------------- actuators


def test_a_stuck_servo_stays_where_it_was_and_is_reported_once():
    vehicle, session = make()
    fly(vehicle, session)
    session.receive(WritePort16(10000, 0xFF))
    session.receive(StateTxOn())
    session.take_outgoing()
    held = vehicle.airframe.plant.u_applied[1]
    vehicle.inject_failure(Failure(FailureUnit.SERVO, FailureType.STUCK, 2))
    out = step(vehicle, session, 40)
    assert errors(out) == [(20, HealthBit.SERVO_CYCLIC_X)]
    assert vehicle.airframe.plant.u_applied[1] == held
    states = [m for m in out if isinstance(m, StateReport)]
    assert all(s.health == Health(1 << HealthBit.SERVO_CYCLIC_X, 0) for s in states)
    vehicle.clear_failure(FailureUnit.SERVO, 2)
    out = step(vehicle, session, 2)
    assert errors(out) == [(21, HealthBit.SERVO_CYCLIC_X)]
    assert [m for m in out if isinstance(m, StateReport)][-1].health == Health(0, 0)


def test_engine_out_at_20_m_spins_the_rotor_down_descends_and_crashes():
    vehicle, session = make()
    fly(vehicle, session, 20.0)
    vehicle.inject_failure(Failure(FailureUnit.ENGINE))
    rpm = [vehicle.airframe.outputs()[12]]
    out = []
    while not vehicle.crashed:
        assert vehicle.time_s < 200
        out += step(vehicle, session)
        rpm.append(vehicle.airframe.outputs()[12])
    assert all(b <= a + 1e-9 for a, b in zip(rpm, rpm[1:])) and rpm[-1] < 0.5 * rpm[0]  # spins down, never up
    crash = [e for e in errors(out) if e[0] == 23]
    assert errors(out)[:2] == [(20, HealthBit.ENGINE), (22, FailsafeAction.LANDING)]
    assert len(crash) == 1 and crash[0][1] > 100 * vehicle.failsafe_params.crash_speed_m_s  # cm/s
    assert (21, HealthBit.ENGINE) not in errors(out)
    assert vehicle.phase is FlightPhase.LANDED and not vehicle.armed
    assert vehicle.health_bits & (1 << HealthBit.CRASHED)


def test_after_a_crash_only_ping_read_and_the_state_stream_are_executed():
    vehicle, session = make()
    fly(vehicle, session, 20.0)
    vehicle.inject_failure(Failure(FailureUnit.ENGINE))
    step_until(vehicle, session, lambda v: v.crashed, 60)
    refused = {
        WritePort16(10121, 1): 10121, WritePort16(10000, 0xFF): 10000, WritePort32(10119, 800): 10119,
        Hover(): 0x20, ClearWaypoints(): 0x22, CartesianWaypoint(1.0, 1.0, 3.0, 0.0): ord("X"),
    }
    for message, detail in refused.items():
        session.receive(message)
        assert session.take_outgoing() == [ErrorReport(24, detail)]
    for message in (Ping(5), ReadPort(10000), StateTxOn(), StateTxOff()):
        session.receive(message)
        (answer,) = session.take_outgoing()
        assert not isinstance(answer, ErrorReport)
    with pytest.raises(DspError) as exc:
        vehicle.take_off()
    assert exc.value.code == 24
    assert errors(step(vehicle, session, 100)) == []  # 23 was sent once


def test_a_tilt_beyond_the_crash_angle_is_a_crash_with_detail_0():
    vehicle, session = make(crash_angle_deg=30.0)
    fly(vehicle, session)
    knock_over(vehicle)
    out = step(vehicle, session)
    assert (23, 0) in errors(out) and vehicle.crashed


def test_a_wreck_struck_in_the_air_falls_flying_and_is_landed_once_down():
    """Struck at 10 m, it is in the air, disarmed, until the ground (not landed at the crash), and
    the impact below is no second crash."""
    vehicle, session = make(crash_angle_deg=30.0)
    fly(vehicle, session, 10.0)
    session.receive(StateTxOn())
    knock_over(vehicle)
    out = step(vehicle, session)
    assert vehicle.crashed and not vehicle.armed and vehicle.phase is FlightPhase.FLYING
    out += step_until(vehicle, session, lambda v: v.phase is FlightPhase.LANDED, 30)
    assert vehicle.airframe.on_ground and vehicle.airframe.outputs()[2] == 0.0
    assert [e for e in errors(out) if e[0] == 23] == [(23, 0)]
    states = [m for m in out if isinstance(m, StateReport) and m.status is not None]
    assert states[0].status.flying and not states[-1].status.flying  # flying while it fell, then down


def test_a_wreck_falling_from_its_take_off_is_in_the_air_for_mavlink_until_down():
    """Knocked over while taking off, it stays TAKING_OFF until the ground (no "Takeoff complete");
    MAVLink's landed state says IN_AIR meanwhile (it is neither taking off nor landing), ON_GROUND
    once down; HEARTBEAT says EMERGENCY throughout."""
    from protocol.mavlink.dialect import mavlink as mav
    from protocol.mavlink.flavour import get_flavour
    from protocol.mavlink.telemetry import TelemetryBuilder

    vehicle, session = make(crash_angle_deg=30.0)
    telemetry = TelemetryBuilder(vehicle, get_flavour("px4"))

    def landed_state():
        return telemetry.extended_sys_state(telemetry.snapshot()).landed_state

    vehicle.take_off(10_000)
    step_until(vehicle, session, lambda v: v.airframe.outputs()[2] > 2_000.0, 30)
    assert vehicle.phase is FlightPhase.TAKING_OFF and landed_state() == mav.MAV_LANDED_STATE_TAKEOFF
    knock_over(vehicle)
    step(vehicle, session)
    assert vehicle.crashed and vehicle.phase is FlightPhase.TAKING_OFF and not vehicle.airframe.on_ground
    assert landed_state() == mav.MAV_LANDED_STATE_IN_AIR
    assert telemetry.heartbeat(get_flavour("px4").initial_mode).system_status == mav.MAV_STATE_EMERGENCY
    step_until(vehicle, session, lambda v: v.phase is FlightPhase.LANDED, 30)
    assert landed_state() == mav.MAV_LANDED_STATE_ON_GROUND


def test_a_crash_is_told_in_the_same_words_on_every_channel(caplog):
    """The DSP log, the health log, the recording and MAVLink's STATUSTEXT (50 characters) all use
    Crashed.cause."""
    from protocol.mavlink.health import event_text
    from sitl.core.events import Crashed
    from sitl.runtime.health_log import HealthLog
    from sitl.runtime.recording.recorder import describe_event

    causes = {Crashed(0, 9_700.0, 0.0): "touchdown at 9.70 m/s", Crashed(0, 0.0, 62.4): "tilt 62 deg",
              Crashed(0, 99_990.0, 0.0, 255): "collision with robot 255 at 99.99 m/s"}
    for event, cause in causes.items():
        assert event.cause == cause
        text = event_text(event).text
        assert text == f"Crashed: {cause}" and len(text) <= 50
        assert describe_event(event)[0].startswith(f"crashed: {cause};")
        caplog.clear()
        HealthLog().after_step(None, [event])
        assert caplog.records[-1].getMessage() == f"0.00 s: crashed ({cause}): motors off, commands refused until restart"


def test_a_gentle_landing_is_no_crash():
    vehicle, session = make()
    fly(vehicle, session)
    vehicle.land()
    out = step_until(vehicle, session, lambda v: v.phase is FlightPhase.LANDED, 60)
    assert not vehicle.crashed and errors(out) == []


def test_tail_rotor_loss_spins_the_helicopter_and_lands_it():
    vehicle, session = make()
    fly(vehicle, session, 10.0)
    vehicle.inject_failure(Failure(FailureUnit.TAIL_ROTOR))
    out = step(vehicle, session, 20)
    assert errors(out) == [(20, HealthBit.TAIL_ROTOR), (22, FailsafeAction.LANDING)]
    assert abs(vehicle.airframe.outputs()[11]) > 500  # steps/s: it spins
    assert vehicle.landing


# --------------------------------------------------------------------------- sensors and the GPS-loss failsafe


def test_gps_loss_holds_on_the_estimate_then_lands_and_clears():
    vehicle, session = make(gps_land_after_s=4.0)
    fly(vehicle, session)
    vehicle.inject_failure(Failure(FailureUnit.GPS))
    out = step(vehicle, session, 2)
    assert errors(out) == [(20, HealthBit.GPS), (22, FailsafeAction.HOVER)] and vehicle.hover
    out = step_until(vehicle, session, lambda v: v.landing, 5)
    assert errors(out) == [(22, FailsafeAction.LANDING)] and vehicle.time_s >= 4.0
    out = step_until(vehicle, session, lambda v: v.phase is FlightPhase.LANDED, 30)
    assert not vehicle.crashed and vehicle.failsafe is FailsafeAction.NONE
    vehicle.clear_failure(FailureUnit.GPS)
    assert errors(step(vehicle, session)) == [(21, HealthBit.GPS)]


def test_gps_back_before_the_landing_ends_the_hover_failsafe():
    vehicle, session = make(gps_land_after_s=4.0)
    fly(vehicle, session)
    vehicle.inject_failure(Failure(FailureUnit.GPS, FailureType.STUCK))
    step(vehicle, session, 20)
    vehicle.clear_failure(FailureUnit.GPS)
    out = step(vehicle, session, 200)
    assert errors(out) == [(21, HealthBit.GPS)]
    assert vehicle.failsafe is FailsafeAction.NONE and vehicle.hover and vehicle.flying


def test_a_noisy_gps_is_reported_but_flown_through():
    vehicle, session = make()
    fly(vehicle, session)
    vehicle.inject_failure(Failure(FailureUnit.GPS, FailureType.NOISY))
    out = step(vehicle, session, 100)
    assert errors(out) == [(20, HealthBit.GPS)] and vehicle.failsafe is FailsafeAction.NONE


# --------------------------------------------------------------------------- the ground link


def test_an_injected_link_loss_drops_everything_both_ways_for_its_time():
    vehicle, session = make()
    session.receive(StateTxOn())
    session.take_outgoing()
    vehicle.inject_failure(Failure(FailureUnit.GROUND_LINK, duration_s=1.0))
    assert step(vehicle, session, 5) == []  # no state, no error 20: the link is down
    session.receive(Ping(1))
    assert session.take_outgoing() == [] and session.stats.dropped > 5
    out = step_until(vehicle, session, lambda v: not v.link_down, 2)
    assert (21, HealthBit.GROUND_LINK) in errors(out)
    session.receive(Ping(2))
    assert isinstance(session.take_outgoing()[0], PingAck)


def test_the_dsp_link_timeout_is_off_by_default():
    vehicle, session = make()
    session.receive(Ping(1))
    fly(vehicle, session)
    out = step(vehicle, session, int(60 / T))
    assert errors(out) == [] and vehicle.flying


def test_the_opt_in_dsp_link_timeout_hovers_then_lands():
    vehicle, session = make(dsp_link_timeout_s=2.0, link_hover_s=3.0)
    session.receive(Ping(1))  # the watch starts with the first frame
    session.take_outgoing()
    out = fly(vehicle, session, 10.0)  # a 10 m climb outlasts the 2 s timeout: the failsafe engages in it
    out += step_until(vehicle, session, lambda v: v.phase is FlightPhase.LANDED, 60)
    assert errors(out) == [(20, HealthBit.GROUND_LINK), (22, FailsafeAction.HOVER), (22, FailsafeAction.LANDING)]
    assert not vehicle.crashed
    session.receive(Ping(2))  # the PC speaks again
    assert isinstance(session.take_outgoing()[0], PingAck)
    assert errors(step(vehicle, session)) == [(21, HealthBit.GROUND_LINK)]


def test_a_link_failsafe_with_rtl_returns_home_then_lands():
    vehicle, session = make(dsp_link_timeout_s=1.0, link_hover_s=1.0, dsp_link_action="rtl")
    vehicle.push_waypoint(vehicle.enu_waypoint(6.0, 0.0, 3.0, 0.0))
    fly(vehicle, session)
    session.receive(Ping(1))  # the watch starts with the first frame; then silence while the waypoint is flown
    session.take_outgoing()
    out = step_until(vehicle, session, lambda v: v.phase is FlightPhase.LANDED, 120)
    assert errors(out) == [(20, HealthBit.GROUND_LINK), (22, FailsafeAction.HOVER), (22, FailsafeAction.RETURNING),
                           (22, FailsafeAction.LANDING)]
    x, y = vehicle.airframe.outputs()[:2]
    assert math.hypot(x, y) < 600.0


def test_the_health_group_test_vector():
    report = StateReport.of(1000, health=Health(0x0201, 1))
    assert encode(report).hex(" ").upper() == "24 53 09 80 00 E8 03 00 00 01 02 01 35"
    assert Receiver(Direction.DSP_TO_PC).feed(encode(report)) == [report]


@pytest.mark.parametrize(("px4", "unit", "instance", "failure"), [
    ((4, 1, 0), FailureUnit.GPS, 0, Failure(FailureUnit.GPS)),  # MAVSDK: GPS off
    ((4, 2, 1), FailureUnit.GPS, 0, Failure(FailureUnit.GPS, FailureType.STUCK)),
    ((4, 3, 0), FailureUnit.GPS, 0, Failure(FailureUnit.GPS, FailureType.NOISY)),
    ((4, 0, 0), FailureUnit.GPS, 0, None),  # OK: clear it
    ((0, 1, 0), FailureUnit.ATTITUDE_SENSOR, 0, Failure(FailureUnit.ATTITUDE_SENSOR)),
    ((101, 1, 1), FailureUnit.ENGINE, 0, Failure(FailureUnit.ENGINE)),
    ((101, 1, 2), FailureUnit.TAIL_ROTOR, 0, Failure(FailureUnit.TAIL_ROTOR)),
    ((102, 2, 3), FailureUnit.SERVO, 3, Failure(FailureUnit.SERVO, FailureType.STUCK, 3)),
    ((102, 5, 5), FailureUnit.SERVO, 5, Failure(FailureUnit.SERVO, FailureType.SLOW, 5)),
    ((105, 1, 0), FailureUnit.GROUND_LINK, 0, Failure(FailureUnit.GROUND_LINK)),
])
def test_px4_failure_injection_maps_to_this_helicopters_failures(px4, unit, instance, failure):
    from sitl.core.faults import from_px4

    request = from_px4(*px4)
    assert (request.unit, request.instance, request.failure) == (unit, instance, failure)


@pytest.mark.parametrize("px4", [(3, 1, 0), (100, 1, 0), (4, 6, 0), (4, 5, 0), (102, 1, 2), (102, 2, 0),
                                 (101, 2, 1), (4, 1, 3)])
def test_px4_combinations_this_helicopter_lacks_are_unsupported(px4):
    from sitl.core.faults import from_px4

    with pytest.raises(UnsupportedFailure):
        from_px4(*px4)


def test_an_injected_link_loss_is_noticed_only_by_a_link_watch():
    vehicle, session = make()  # no DSP link timeout: the vehicle cannot tell the link is gone
    session.receive(Ping(1))
    fly(vehicle, session)
    vehicle.inject_failure(Failure(FailureUnit.GROUND_LINK))
    step(vehicle, session, int(30 / T))
    assert vehicle.failsafe is FailsafeAction.NONE and vehicle.flying
    assert vehicle.health_bits == 1 << HealthBit.GROUND_LINK  # the simulator reports what it injects
    watched, session = make(dsp_link_timeout_s=2.0, link_hover_s=60.0)
    fly(watched, session)
    session.receive(Ping(1))  # the watch starts
    watched.inject_failure(Failure(FailureUnit.GROUND_LINK))
    step(watched, session, 39)  # 1.95 s of silence
    assert watched.failsafe is FailsafeAction.NONE
    step(watched, session, 2)
    assert watched.failsafe is FailsafeAction.HOVER and watched.hover
