"""What has failed, in MAVLink's terms: SYS_STATUS sensor bits, HEARTBEAT's system status, the GPS fix,
the wind the vehicle estimates, and a STATUSTEXT for each fault, failsafe, crash and wind change.

Everything is read from the vehicle core (``Vehicle.health_bits``, ``failsafe``, ``failsafe_cause``,
``crashed``, ``faults``, ``estimated_wind_mm_s``) each time a message is built, so it always says what
is in force now, however the failure was injected (MAVLink, console, scenario, campaign).

=====================  ===========================================================================
failure (health bit)   SYS_STATUS bits reported present and enabled but *unhealthy*
=====================  ===========================================================================
gps                    GPS, XY_POSITION_CONTROL (GPS_RAW_INT: NO_FIX when off, 0 satellites)
attitude_sensor        3D_GYRO, 3D_ACCEL, 3D_MAG, AHRS, ATTITUDE_STABILIZATION
rotor_speed_sensor     PROPULSION (the rotor-speed governor has no reading)
servo 1, 2, 3, 5       MOTOR_OUTPUTS
tail_rotor             MOTOR_OUTPUTS, YAW_POSITION
engine                 PROPULSION
crashed                PREARM_CHECK (the vehicle refuses every command)
=====================  ===========================================================================

HEARTBEAT.system_status: EMERGENCY when crashed or landing on a flight-critical failure; CRITICAL while
a failsafe is engaged or any failure is in force; otherwise ACTIVE in the air or armed, STANDBY on the
ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.core import events as ev
from sitl.core.failsafe import FailsafeAction, FailsafeCause
from sitl.core.faults import FailureType, FailureUnit, HealthBit
from sitl.core.separation import Collision, NearMiss
from sitl.core.vehicle import FlightPhase, Vehicle

from .dialect import mavlink as mav
from .mission_items import Text

__all__ = ["UNHEALTHY", "PRESENT", "sensor_health", "system_status", "GpsFix", "gps_fix", "wind_cov",
           "event_text"]

PRESENT = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_BATTERY
           | mav.MAV_SYS_STATUS_SENSOR_PROPULSION | mav.MAV_SYS_STATUS_PREARM_CHECK)
"""SYS_STATUS bits: present and enabled (healthy unless :data:`UNHEALTHY` says otherwise)."""

_ATTITUDE = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
             | mav.MAV_SYS_STATUS_AHRS | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION)
UNHEALTHY: dict[HealthBit, int] = {
    HealthBit.GPS: mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL,
    HealthBit.ATTITUDE_SENSOR: _ATTITUDE,
    HealthBit.ROTOR_SPEED_SENSOR: mav.MAV_SYS_STATUS_SENSOR_PROPULSION,
    HealthBit.SERVO_COLLECTIVE: mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    HealthBit.SERVO_CYCLIC_X: mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    HealthBit.SERVO_CYCLIC_Y: mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    HealthBit.TAIL_ROTOR: mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION,
    HealthBit.SERVO_THROTTLE: mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
    HealthBit.ENGINE: mav.MAV_SYS_STATUS_SENSOR_PROPULSION,
    HealthBit.GROUND_LINK: 0,  # nothing could tell it: the link is down
    HealthBit.CRASHED: mav.MAV_SYS_STATUS_PREARM_CHECK,
}
"""Each health bit of the vehicle -> the SYS_STATUS bits it makes unhealthy."""


def sensor_health(vehicle: Vehicle) -> int:
    """SYS_STATUS ``onboard_control_sensors_health``: :data:`PRESENT` less what has failed."""
    bits = vehicle.health_bits
    health = PRESENT
    if bits:
        for bit, sensors in UNHEALTHY.items():
            if bits & (1 << bit):
                health &= ~sensors
    return health


def system_status(vehicle: Vehicle) -> int:
    """HEARTBEAT ``system_status`` (MAV_STATE) of the vehicle now."""
    if vehicle.crashed or (vehicle.failsafe is FailsafeAction.LANDING
                           and vehicle.failsafe_cause is FailsafeCause.CRITICAL_FAILURE):
        return mav.MAV_STATE_EMERGENCY
    if vehicle.failsafe is not FailsafeAction.NONE or vehicle.health_bits:
        return mav.MAV_STATE_CRITICAL
    if vehicle.armed or vehicle.phase is not FlightPhase.LANDED:
        return mav.MAV_STATE_ACTIVE
    return mav.MAV_STATE_STANDBY


@dataclass(frozen=True)
class GpsFix:
    """GPS_RAW_INT's receiver quality: fix type, satellites, eph and epv (dilution x 100; UINT16_MAX
    unknown), horizontal and vertical accuracy (mm)."""

    fix_type: int
    satellites: int
    eph_cm: int
    epv_cm: int
    h_acc_mm: int
    v_acc_mm: int

    @property
    def has_fix(self) -> bool:
        return self.fix_type >= mav.GPS_FIX_TYPE_2D_FIX


_GOOD_FIX = GpsFix(mav.GPS_FIX_TYPE_3D_FIX, 12, 80, 120, 500, 800)
"""What the model does not have, reported as a constant: a good 3D fix (12 satellites, HDOP 0.8)."""
_NO_FIX = GpsFix(mav.GPS_FIX_TYPE_NO_FIX, 0, 0xFFFF, 0xFFFF, 0, 0)
_NOISY_FIX = GpsFix(mav.GPS_FIX_TYPE_3D_FIX, 5, 800, 1200, 5000, 8000)


def gps_fix(vehicle: Vehicle) -> GpsFix:
    """The receiver's quality with the GPS failure in force: none (off), a good one (stuck: a frozen
    receiver still claims its fix), a poor one (noisy)."""
    failure = vehicle.faults.active.get((FailureUnit.GPS, 0))
    if failure is None or failure.type is FailureType.STUCK:
        return _GOOD_FIX
    return _NO_FIX if failure.type is FailureType.OFF else _NOISY_FIX


def wind_cov(vehicle: Vehicle, time_us: int, alt_amsl_m: float):
    """WIND_COV: the wind the on-board estimator infers (NED, m/s; NaN if it infers none). The model frame
    is North-West-Up, so east = -west, down = -up. Variances and accuracies are not estimated (NaN, 0)."""
    wind = vehicle.estimated_wind_mm_s
    if wind is None:
        north = east = down = math.nan
    else:
        north, east, down = wind[0] * 1e-3, -wind[1] * 1e-3, -wind[2] * 1e-3
    return mav.MAVLink_wind_cov_message(time_us, north, east, down, math.nan, math.nan, alt_amsl_m, 0.0, 0.0)


def event_text(event: ev.Event) -> Text | None:
    """The STATUSTEXT a fault, failsafe, crash, wind, speed-clamp or separation event is told with
    (None for other events)."""
    if isinstance(event, ev.FaultChanged):
        name = event.name.replace("_", " ")
        if event.active:
            return Text(mav.MAV_SEVERITY_CRITICAL, f"Fault: {name}")
        return Text(mav.MAV_SEVERITY_NOTICE, f"Fault cleared: {name}")
    if isinstance(event, ev.FailsafeEngaged):
        what = {FailsafeAction.HOVER: "hold", FailsafeAction.LANDING: "land",
                FailsafeAction.RETURNING: "return home"}.get(FailsafeAction(event.action), event.name)
        return Text(mav.MAV_SEVERITY_CRITICAL, f"Failsafe: {what} ({event.cause})")
    if isinstance(event, ev.FailsafeEnded):
        return Text(mav.MAV_SEVERITY_NOTICE, f"Failsafe ended: {event.cause}")
    if isinstance(event, ev.Crashed):  # at most 46 characters: one STATUSTEXT
        return Text(mav.MAV_SEVERITY_EMERGENCY, f"Crashed: {event.cause}")
    if isinstance(event, ev.WindChanged):
        return Text(mav.MAV_SEVERITY_INFO, event.text.capitalize())
    if isinstance(event, ev.SpeedClamped):
        return Text(mav.MAV_SEVERITY_NOTICE, f"Speed {event.requested_mm_s / 1e3:g} m/s above the envelope: "
                                             f"flying {event.flown_mm_s / 1e3:g} m/s")
    if isinstance(event, NearMiss):
        return Text(mav.MAV_SEVERITY_WARNING, event.describe().capitalize())
    if isinstance(event, Collision):
        return Text(mav.MAV_SEVERITY_CRITICAL, event.describe().capitalize())
    return None
