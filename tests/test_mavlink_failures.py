"""Failures, failsafes and their reports over MAVLink, with real clients on real UDP sockets:

* MAVSDK's ``failure`` plugin turns the GPS off in flight: health shows it, the vehicle engages its
  GPS-loss failsafe and lands; turning it back on clears the fault;
* pymavlink: MAV_CMD_INJECT_FAILURE refused (DENIED) until SYS_FAILURE_EN is 1, UNSUPPORTED for what
  the helicopter does not have; SYS_STATUS, HEARTBEAT, GPS_RAW_INT, WIND_COV and STATUSTEXT say
  what failed and what the wind is;
* pymavlink: the ground station's HEARTBEATs stop -> after [failsafe] mavlink_link_timeout_s
  (simulated time) the vehicle holds, then returns home and lands; recorded;
* the same in lockstep, sans IO (the real codec, a VehicleLink stepped with its vehicle): the timeout
  to the step, the modes that follow the failsafes, the link coming back.
"""

from __future__ import annotations

import math
import struct
import threading

import pytest

from mavlink_support import Gcs, running, wait_until

from model.units import Home
from model.wind import WindParams
from protocol.mavlink.codec import Decoder, Encoder
from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.flavour import Mode, get_flavour
from protocol.mavlink.vehicle_link import VehicleLink
from sitl.core.events import FailsafeEngaged, FaultChanged, PhaseChanged
from sitl.core.failsafe import FailsafeAction, FailsafeCause, FailsafeParams
from sitl.core.faults import Failure, FailureType, FailureUnit
from sitl.core.vehicle import FlightPhase
from sitl.runtime.config import Config
from sitl.runtime.recording import Recorder, layout as L, read_recording
from sitl.runtime.simulation import build_vehicle

GPS = mav.MAV_SYS_STATUS_SENSOR_GPS
MOTORS = mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


def _int_param(value: int) -> float:
    """An INT32 parameter value as PX4 carries it (byte-wise in the float)."""
    return struct.unpack("<f", struct.pack("<i", value))[0]


def _statustexts(gcs: Gcs, seconds: float) -> list[str]:
    return [m.text for m in gcs.collect(seconds) if m.get_type() == "STATUSTEXT"]


# -- MAVSDK's failure plugin ------------------------------------------------------------------------

def test_mavsdk_failure_plugin_turns_gps_off_in_flight_and_back_on():
    pytest.importorskip("mavsdk", reason="MAVSDK (pip install 'hero-sitl[test]') is not installed")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.failure import Failure as FailurePlugin
    from mavsdk.plugins.failure import FailureError, FailureResult, FailureType as Px4Type, FailureUnit as Px4Unit
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import LandedState, Telemetry

    config = Config(failsafe=FailsafeParams(gps_land_after_s=4.0))
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        with running(flavour="px4", speedup=10, config=config) as sim:
            sdk.add_any_connection(f"udpout://127.0.0.1:{sim.port()}")
            drone = sdk.first_autopilot(15.0)
            assert drone is not None
            telemetry, action, failure, param = Telemetry(drone), Action(drone), FailurePlugin(drone), Param(drone)
            wait_until(lambda: telemetry.health_all_ok(), 15, what="health all ok")

            # disabled by default, as PX4's SYS_FAILURE_EN: MAVSDK reads the parameter and refuses
            assert param.get_param_int("SYS_FAILURE_EN") == 0
            with pytest.raises(FailureError) as refused:
                failure.inject(Px4Unit.SENSOR_GPS, Px4Type.OFF, 0)
            assert refused.value.result == FailureResult.DISABLED
            assert sim.probe(lambda v: v.health_bits) == 0
            param.set_param_int("SYS_FAILURE_EN", 1)
            failure.destroy()
            failure = FailurePlugin(drone)  # the plugin reads SYS_FAILURE_EN when it is created

            action.set_takeoff_altitude(4.0)
            action.arm()
            action.takeoff()
            wait_until(lambda: sim.probe(lambda v: v.phase) is FlightPhase.FLYING, 30, what="take-off complete")
            assert telemetry.health().is_global_position_ok

            # GPS off in flight: health shows it, the failsafe holds, then lands
            failure.inject(Px4Unit.SENSOR_GPS, Px4Type.OFF, 0)
            wait_until(lambda: not telemetry.health().is_global_position_ok, 10, what="health to show the GPS loss")
            assert not telemetry.health_all_ok()
            engaged = wait_until(lambda: sim.observer.events_of(FailsafeEngaged), 10, what="the GPS-loss failsafe")
            assert engaged[0].action == FailsafeAction.HOVER and engaged[0].cause == FailsafeCause.GPS_LOST.value
            wait_until(lambda: any(e.action == FailsafeAction.LANDING for e in sim.observer.events_of(FailsafeEngaged)),
                       15, what="the failsafe's landing")
            wait_until(lambda: telemetry.landed_state() == LandedState.ON_GROUND
                       and sim.probe(lambda v: v.phase) is FlightPhase.LANDED, 30, what="landed")
            assert not sim.probe(lambda v: v.crashed)

            # back on: the fault clears and health is all ok again
            failure.inject(Px4Unit.SENSOR_GPS, Px4Type.OK, 0)
            wait_until(lambda: telemetry.health().is_global_position_ok, 10, what="health to show the GPS back")
            assert sim.probe(lambda v: v.health_bits) == 0
            gps_changes = [e.active for e in sim.observer.events_of(FaultChanged) if e.name == "gps"]
            assert gps_changes == [True, False]

            # what this helicopter does not have is UNSUPPORTED
            with pytest.raises(FailureError) as unsupported:
                failure.inject(Px4Unit.SENSOR_BARO, Px4Type.OFF, 0)
            assert unsupported.value.result == FailureResult.UNSUPPORTED
    finally:
        sdk.destroy()


# -- pymavlink: injection and what the messages say ----------------------------------------------------

def _latest(gcs: Gcs, kind: str, cond=None, timeout: float = 5.0):
    msg = gcs.recv(kind, timeout=timeout, cond=cond)
    assert msg is not None, f"no {kind}" + ("" if cond is None else " satisfying the condition")
    return msg


def test_pymavlink_injection_and_the_reports_of_gps_servo_and_wind():
    config = Config(wind=WindParams(speed_m_s=4.0, from_deg=270.0),
                    failsafe=FailsafeParams(gps_land_after_s=600.0))  # hold on a lost GPS while the test reads
    with running(flavour="px4", speedup=10, config=config) as sim:
        gcs = Gcs(sim.port())
        try:
            gcs.connect()
            # healthy on the ground: everything present, enabled and healthy; a 3D fix; STANDBY
            status = _latest(gcs, "SYS_STATUS")
            assert status.onboard_control_sensors_health == status.onboard_control_sensors_present
            assert status.onboard_control_sensors_enabled == status.onboard_control_sensors_present
            assert _latest(gcs, "HEARTBEAT").system_status == mav.MAV_STATE_STANDBY
            fix = _latest(gcs, "GPS_RAW_INT")
            assert fix.fix_type == mav.GPS_FIX_TYPE_3D_FIX and fix.satellites_visible > 0

            # disabled until SYS_FAILURE_EN is 1 (PX4: DENIED)
            ack = gcs.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SENSOR_GPS, mav.FAILURE_TYPE_OFF, 0)
            assert ack is not None and ack.result == mav.MAV_RESULT_DENIED
            gcs.mav.param_set_send(1, 1, b"SYS_FAILURE_EN", _int_param(1), mav.MAV_PARAM_TYPE_INT32)
            echo = _latest(gcs, "PARAM_VALUE", cond=lambda m: m.param_id == "SYS_FAILURE_EN")
            assert echo.param_value == _int_param(1)
            ack = gcs.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SENSOR_BARO, mav.FAILURE_TYPE_OFF, 0)
            assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED
            ack = gcs.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SYSTEM_SERVO, mav.FAILURE_TYPE_STUCK, 9)
            assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED
            assert sim.probe(lambda v: v.health_bits) == 0

            # the take-off, in wind
            assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
            assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 17.0).result == mav.MAV_RESULT_ACCEPTED
            wait_until(lambda: sim.probe(lambda v: v.phase) is FlightPhase.FLYING, 30, what="take-off complete")
            assert _latest(gcs, "HEARTBEAT").system_status == mav.MAV_STATE_ACTIVE

            # WIND_COV is the wind the vehicle estimates: 4 m/s from the west blows east (NED y > 0)
            def estimated_east():
                wind = _latest(gcs, "WIND_COV")
                return wind if abs(wind.wind_y - 4.0) < 1.0 else None
            wind = wait_until(estimated_east, 30, what="WIND_COV near 4 m/s east")
            assert abs(wind.wind_x) < 1.0 and math.isfinite(wind.wind_z)
            ours = sim.probe(lambda v: v.estimated_wind_mm_s)
            assert ours is not None and abs(-ours[1] / 1e3 - wind.wind_y) < 1.0

            # GPS off: SYS_STATUS unhealthy GPS, no fix, CRITICAL, told in STATUSTEXT, mode HOLD
            gcs.flush()
            ack = gcs.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SENSOR_GPS, mav.FAILURE_TYPE_OFF, 0)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
            status = _latest(gcs, "SYS_STATUS", cond=lambda m: not m.onboard_control_sensors_health & GPS)
            assert status.onboard_control_sensors_present & GPS and status.onboard_control_sensors_enabled & GPS
            assert status.onboard_control_sensors_health & MOTORS
            fix = _latest(gcs, "GPS_RAW_INT", cond=lambda m: m.fix_type == mav.GPS_FIX_TYPE_NO_FIX)
            assert fix.satellites_visible == 0 and fix.lat == 0 and fix.lon == 0
            _latest(gcs, "HEARTBEAT", cond=lambda m: m.system_status == mav.MAV_STATE_CRITICAL)
            assert sim.link(lambda link: link.mode) is Mode.HOLD
            texts = [m.text for m in gcs.backlog if m.get_type() == "STATUSTEXT"] + _statustexts(gcs, 1.0)
            assert "Fault: gps" in texts and "Failsafe: hold (GPS lost)" in texts

            # the throttle servo slow too: motor outputs unhealthy; clearing both brings everything back
            ack = gcs.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SYSTEM_SERVO, mav.FAILURE_TYPE_SLOW, 5)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
            _latest(gcs, "SYS_STATUS", cond=lambda m: not m.onboard_control_sensors_health & MOTORS)
            for unit, instance in ((mav.FAILURE_UNIT_SYSTEM_SERVO, 5), (mav.FAILURE_UNIT_SENSOR_GPS, 0)):
                ack = gcs.command(mav.MAV_CMD_INJECT_FAILURE, unit, mav.FAILURE_TYPE_OK, instance)
                assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
            status = _latest(gcs, "SYS_STATUS", cond=lambda m: m.onboard_control_sensors_health & GPS
                             and m.onboard_control_sensors_health & MOTORS)
            assert not sim.probe(lambda v: v.crashed)
            assert status.onboard_control_sensors_health == status.onboard_control_sensors_present
            _latest(gcs, "GPS_RAW_INT", cond=lambda m: m.fix_type == mav.GPS_FIX_TYPE_3D_FIX)
            _latest(gcs, "HEARTBEAT", cond=lambda m: m.system_status == mav.MAV_STATE_ACTIVE)
            assert sim.probe(lambda v: v.health_bits) == 0

            # an engine failure: a landing on a flight-critical failure is an EMERGENCY
            gcs.flush()
            sim.probe(lambda v: v.inject_failure(Failure(FailureUnit.ENGINE, FailureType.OFF)))
            assert gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HEARTBEAT).result == 0
            assert _latest(gcs, "HEARTBEAT").system_status == mav.MAV_STATE_EMERGENCY
            assert gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE).result == 0
            assert _latest(gcs, "EXTENDED_SYS_STATE").landed_state == mav.MAV_LANDED_STATE_LANDING
            status = _latest(gcs, "SYS_STATUS",
                             cond=lambda m: not m.onboard_control_sensors_health & mav.MAV_SYS_STATUS_SENSOR_PROPULSION)
            assert status.onboard_control_sensors_health & GPS
        finally:
            gcs.close()


# -- pymavlink: ground-station heartbeat loss -> hold, return home, land ---------------------------------

class _Heartbeats:
    """A ground station's 1 Hz heartbeat, sent at 20 Hz of wall time so that at a speed-up of 10 it stays
    well inside the link timeout (5 s of simulated time); ``stop()`` is the ground station going silent."""

    def __init__(self, gcs: Gcs) -> None:
        self._gcs = gcs
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self._gcs.heartbeat()

    def __enter__(self) -> "_Heartbeats":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def __exit__(self, *exc) -> None:
        self.stop()


def test_pymavlink_heartbeat_loss_holds_then_returns_home_and_lands(tmp_path):
    config = Config(failsafe=FailsafeParams(mavlink_link_timeout_s=5.0, link_hover_s=3.0, mavlink_link_action="rtl"))
    recorder = Recorder(tmp_path / "link_loss.rrd")
    with running(flavour="px4", speedup=10, config=config, extra=(recorder,)) as sim:
        gcs = Gcs(sim.port())
        try:
            gcs.connect()
            with _Heartbeats(gcs) as heartbeats:
                assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mav.MAV_RESULT_ACCEPTED
                assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 17.0).result == mav.MAV_RESULT_ACCEPTED
                wait_until(lambda: sim.probe(lambda v: v.phase) is FlightPhase.FLYING, 30, what="take-off complete")
                lat, lon = sim.probe(lambda v: v.home.to_geographic(8000.0, 0.0))  # 8 m north
                ack = gcs.command_int(mav.MAV_CMD_DO_REPOSITION, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                      (-1.0, 0.0, 0.0, math.nan), int(lat * 1e7), int(lon * 1e7), 5.0)
                assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
                wait_until(lambda: sim.probe(lambda v: v.airframe.outputs()[0] > 7000.0 and v.airframe.arrived), 40,
                           what="8 m north")
                assert not sim.observer.events_of(FailsafeEngaged)  # heartbeats keep the link alive
                heartbeats.stop()
                silent_from_s = sim.probe(lambda v: v.time_s)

            gcs.flush()
            engaged = wait_until(lambda: sim.observer.events_of(FailsafeEngaged), 30, what="the link failsafe")
            assert engaged[0].action == FailsafeAction.HOVER and engaged[0].cause == FailsafeCause.LINK_LOST.value
            # at the timeout (simulated time), within a heartbeat period of the last one sent
            hover_s = engaged[0].time_ms / 1e3
            assert 5.0 - 1.0 <= hover_s - silent_from_s <= 5.0 + 0.1
            wait_until(lambda: any(e.action == FailsafeAction.RETURNING for e in sim.observer.events_of(FailsafeEngaged)),
                       30, what="the return home")
            returning = next(e for e in sim.observer.events_of(FailsafeEngaged) if e.action == FailsafeAction.RETURNING)
            assert returning.time_ms - engaged[0].time_ms == pytest.approx(3000, abs=100)
            wait_until(lambda: sim.probe(lambda v: v.phase) is FlightPhase.LANDED, 60, what="landed")
            x, y, _ = sim.probe(lambda v: v.airframe.outputs()[:3])
            assert math.hypot(x, y) < 1000.0, f"landed {math.hypot(x, y) / 1e3:.2f} m from home"
            assert not sim.probe(lambda v: v.crashed)
            assert [e.new for e in sim.observer.events_of(PhaseChanged)][-2:] == ["landing", "landed"]

            # reported to the ground station (it still listens): STATUSTEXT, CRITICAL and the RTL mode
            texts = [m.text for m in gcs.backlog if m.get_type() == "STATUSTEXT"] + _statustexts(gcs, 0.5)
            assert "Failsafe: hold (ground link lost)" in texts
            assert "Failsafe: return home (ground link lost)" in texts
            assert sim.link(lambda link: link.mode) is Mode.RTL
        finally:
            gcs.close()
    # and recorded: the failsafe's stages on /events/faults, the failsafe stage series
    recording = read_recording(tmp_path / "link_loss.rrd")
    texts = [text for _, _, _, text in recording.events("faults")]
    assert "failsafe hover (stage 1): ground link lost" in texts
    assert "failsafe returning (stage 3): ground link lost" in texts
    assert any(text.startswith("fault: ground link") for text in texts)
    _, health = recording.scalars(L.STATUS_HEALTH)
    assert {1, 3} <= set(health[:, 1].astype(int))


def test_injected_ground_link_loss_silences_mavlink_both_ways():
    config = Config()
    with running(flavour="px4", speedup=10, config=config) as sim:
        gcs = Gcs(sim.port())
        try:
            gcs.connect()
            sim.probe(lambda v: v.inject_failure(Failure(FailureUnit.GROUND_LINK, FailureType.OFF, duration_s=30.0)))
            gcs.flush(0.3)
            assert gcs.collect(0.3) == []  # nothing leaves the vehicle
            before = sim.link(lambda link: link.received)
            gcs.heartbeat()
            ping = gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, timeout=0.3)
            assert ping is None
            assert sim.link(lambda link: link.received) == before and sim.link(lambda link: link.dropped) > 0
            # the loss ends after its 30 s (simulated): the vehicle is heard again
            wait_until(lambda: gcs.recv("HEARTBEAT", timeout=0.2) is not None, 10, what="the vehicle's HEARTBEAT")
            assert gcs.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0
        finally:
            gcs.close()


# -- the same link failsafe in lockstep, sans IO: exact simulated timing, the modes that follow it -------

class _LockstepGcs:
    """A ground station's messages packed and decoded by the real codec, fed to a VehicleLink stepped
    in lockstep with its vehicle (the wall time passed to the link is the simulated time)."""

    def __init__(self, vehicle, flavour: str = "px4") -> None:
        self.vehicle = vehicle
        self.link = VehicleLink(vehicle, get_flavour(flavour), 0.0)
        self.link.add_peer("gcs", 0.0, announced=True)
        self._encoder, self._decoder = Encoder(255, 190), Decoder()
        self.out: list = []
        self.last_heartbeat_s: float | None = None

    def send(self, msg) -> None:
        for decoded in self._decoder.datagram(self._encoder.encode(msg)):
            self.link.receive("gcs", decoded, self.vehicle.time_s)
        self.out += [m for _, m in self.link.take_output()]

    def command(self, command: int, *params) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(1, 1, command, 0, *p))
        return next(m.result for m in reversed(self.out) if m.get_type() == "COMMAND_ACK" and m.command == command)

    def heartbeat(self) -> None:
        self.last_heartbeat_s = self.vehicle.time_s
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def step(self, heartbeat_every_s: float | None = None) -> list:
        v, link = self.vehicle, self.link
        if heartbeat_every_s is not None and v.steps % round(heartbeat_every_s * 1000 / v.period_ms) == 0:
            self.heartbeat()
        link.before_step(v.time_s)
        v.step()
        events = v.take_events()
        link.after_step(events, v.time_s)
        self.out += [m for _, m in link.take_output()]
        return events

    def texts(self) -> list[str]:
        return [m.text for m in self.out if m.get_type() == "STATUSTEXT"]


def test_lockstep_link_failsafe_exact_timing_and_modes():
    config = Config(failsafe=FailsafeParams(mavlink_link_timeout_s=5.0, link_hover_s=3.0, mavlink_link_action="rtl"))
    vehicle = build_vehicle(config, home=Home(37.4, -6.0, 0.0))
    gcs = _LockstepGcs(vehicle)
    gcs.heartbeat()
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
    assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 5.0) == mav.MAV_RESULT_ACCEPTED
    while vehicle.phase is not FlightPhase.FLYING:
        gcs.step(heartbeat_every_s=1.0)
    lat, lon = vehicle.home.to_geographic(10000.0, 0.0)
    assert gcs.command(mav.MAV_CMD_DO_REPOSITION, -1.0, 0.0, 0.0, math.nan, lat, lon, 5.0) == 0
    for _ in range(int(30 / 0.05)):
        gcs.step(heartbeat_every_s=1.0)
    assert vehicle.failsafe is FailsafeAction.NONE and gcs.link.mode is Mode.GUIDED
    last_heard_s = gcs.last_heartbeat_s
    engaged = []
    while vehicle.phase is not FlightPhase.LANDED:
        engaged += [e for e in gcs.step() if isinstance(e, FailsafeEngaged)]
        assert vehicle.time_s < 120, "not landed in 120 s"
    hover, returning, landing = engaged
    assert (hover.action, returning.action, landing.action) == (FailsafeAction.HOVER, FailsafeAction.RETURNING,
                                                                FailsafeAction.LANDING)
    assert hover.time_ms - round(last_heard_s * 1000) == 5000  # the timeout, to the step
    assert returning.time_ms - hover.time_ms == 3000
    x, y, _ = vehicle.airframe.outputs()[:3]
    assert math.hypot(x, y) < 1000.0 and not vehicle.crashed
    assert gcs.link.mode is Mode.RTL  # the return's landing stays RTL, as PX4's
    hb = gcs.link.telemetry.heartbeat(gcs.link.mode)
    assert hb.system_status == mav.MAV_STATE_CRITICAL  # on the ground, the link still lost
    assert {"Failsafe: hold (ground link lost)", "Failsafe: return home (ground link lost)",
            "Failsafe: land (ground link lost)", "Fault: ground link"} <= set(gcs.texts())
    # the ground station speaks again: the link is back, the fault clears, the vehicle is on standby
    gcs.heartbeat()
    gcs.step()
    assert vehicle.health_bits == 0 and "Fault cleared: ground link" in gcs.texts()
    assert gcs.link.telemetry.heartbeat(gcs.link.mode).system_status == mav.MAV_STATE_STANDBY


def test_lockstep_gps_failsafe_modes_hold_then_land_and_a_critical_failure_lands_at_once():
    config = Config(failsafe=FailsafeParams(gps_land_after_s=4.0))
    vehicle = build_vehicle(config, home=Home(37.4, -6.0, 0.0))
    gcs = _LockstepGcs(vehicle)
    assert gcs.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert gcs.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 5.0) == 0
    while vehicle.phase is not FlightPhase.FLYING:
        gcs.step()
    gcs.send(mav.MAVLink_param_set_message(1, 1, b"SYS_FAILURE_EN", _int_param(1), mav.MAV_PARAM_TYPE_INT32))
    assert gcs.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SENSOR_GPS, mav.FAILURE_TYPE_STUCK, 0) == 0
    gcs.step()
    assert gcs.link.mode is Mode.HOLD and vehicle.failsafe is FailsafeAction.HOVER
    for _ in range(int(4.0 / 0.05)):
        gcs.step()
    assert gcs.link.mode is Mode.LAND and vehicle.phase is FlightPhase.LANDING
    assert gcs.link.telemetry.heartbeat(gcs.link.mode).system_status == mav.MAV_STATE_CRITICAL
    # a flight-critical failure (the tail rotor, PX4's motor 2) lands at once: LAND mode, EMERGENCY
    vehicle2 = build_vehicle(config, home=Home(37.4, -6.0, 0.0))
    gcs2 = _LockstepGcs(vehicle2)
    gcs2.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs2.command(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 5.0)
    while vehicle2.phase is not FlightPhase.FLYING:
        gcs2.step()
    gcs2.send(mav.MAVLink_param_set_message(1, 1, b"SYS_FAILURE_EN", _int_param(1), mav.MAV_PARAM_TYPE_INT32))
    assert gcs2.command(mav.MAV_CMD_INJECT_FAILURE, mav.FAILURE_UNIT_SYSTEM_MOTOR, mav.FAILURE_TYPE_OFF, 2) == 0
    gcs2.step()
    assert gcs2.link.mode is Mode.LAND and vehicle2.failsafe is FailsafeAction.LANDING
    assert gcs2.link.telemetry.heartbeat(gcs2.link.mode).system_status == mav.MAV_STATE_EMERGENCY
    assert "Fault: tail rotor" in gcs2.texts() and "Failsafe: land (flight-critical failure)" in gcs2.texts()
