"""The vehicle's state as MAVLink telemetry (NED frame, MAVLink units).

One :class:`Snapshot` per step in which something is due, taken from
:meth:`Vehicle.dsp_state <sitl.core.vehicle.Vehicle.dsp_state>` -- what the DSP
reports, with its sensor noise -- and turned into each message by
:class:`TelemetryBuilder`. Conversions: the model frame is North-West-Up
with yaw counter-clockwise; MAVLink is North-East-Down with yaw clockwise,
so east = -west, down = -up, pitch = -pitch_model, yaw = -yaw_model (roll
is the same). Times (``time_boot_ms``, ``time_usec``) are the vehicle's
simulated time since start.

What the model does not have is reported as a constant and documented as
such: the battery (a full 4S pack: 16.8 V, 100 %), the GNSS quality
(3D fix, 12 satellites, HDOP 0.8) and the terrain (flat, at home's
altitude). SYSTEM_TIME carries the wall clock's Unix time (as a real
autopilot's GPS-disciplined clock would) and the simulated time since
boot. The SYS_STATUS health bits report every sensor present, enabled and
healthy and the pre-arm check passed, which is what a ground station
(MAVSDK's ``health_all_ok``/``is_armable``, QGC's "Ready to fly") needs to
accept the vehicle; the ArduPilot flavour also reports the geofence
healthy, as ArduPilot does without a fence (MAVProxy says "fence breach"
otherwise) -- until something fails: what
has failed, HEARTBEAT's system status, the GPS fix and WIND_COV come from
:mod:`~protocol.mavlink.health`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.core.vehicle import DspState, FlightPhase, Vehicle

from .dialect import mavlink as mav
from .flavour import Flavour, Mode
from .health import PRESENT, gps_fix, sensor_health, system_status, wind_cov

__all__ = ["Snapshot", "TelemetryBuilder", "BUILDERS", "SENSORS", "LANDED_STATE", "CAPABILITIES"]

SENSORS = PRESENT
"""SYS_STATUS bits: present and enabled (healthy unless something failed, :func:`~protocol.mavlink.health.sensor_health`)."""

LANDED_STATE = {
    FlightPhase.LANDED: mav.MAV_LANDED_STATE_ON_GROUND,
    FlightPhase.TAKING_OFF: mav.MAV_LANDED_STATE_TAKEOFF,
    FlightPhase.FLYING: mav.MAV_LANDED_STATE_IN_AIR,
    FlightPhase.LANDING: mav.MAV_LANDED_STATE_LANDING,
}

CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
"""AUTOPILOT_VERSION capabilities, plus the flavour's parameter encoding."""

STATUSTEXT_CHUNK = 50
"""Characters of STATUSTEXT's text field."""
BATTERY_MV = 16800
BATTERY_CELLS = 4


@dataclass(frozen=True)
class Snapshot:
    """The state of one step in MAVLink's terms (NED, SI units, degrees where MAVLink wants them)."""

    time_ms: int
    lat_e7: int
    lon_e7: int
    alt_amsl_mm: int
    rel_alt_mm: int
    north_m: float
    east_m: float
    down_m: float
    vn: float
    ve: float
    vd: float
    roll: float
    pitch: float
    yaw: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float
    servos: tuple[int, ...]
    throttle_pct: int
    phase: FlightPhase
    armed: bool
    crashed: bool

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE: the phase's, but IN_AIR for a wreck still falling (crashed in the air, it
        stays in the phase of its crash, e.g. TAKING_OFF, until it is down: it is neither taking off
        nor landing)."""
        if self.crashed and self.phase is not FlightPhase.LANDED:
            return mav.MAV_LANDED_STATE_IN_AIR
        return LANDED_STATE[self.phase]

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.yaw) % 360.0

    @property
    def groundspeed(self) -> float:
        return math.hypot(self.vn, self.ve)


def _clamp(value: float, lo: int, hi: int) -> int:
    return max(lo, min(hi, int(round(value))))


class TelemetryBuilder:
    """Builds the vehicle's MAVLink messages from snapshots and the link's state."""

    def __init__(self, vehicle: Vehicle, flavour: Flavour, version_hash: bytes = bytes(8)) -> None:
        self.vehicle = vehicle
        self.flavour = flavour
        self.version_hash = list(version_hash[:8].ljust(8, b"\0"))
        """AUTOPILOT_VERSION's flight_custom_version: the first 8 bytes of the running code's hash."""
        self.unix_offset_s = 0.0
        """Unix time minus the link's wall clock (set by the link): SYSTEM_TIME's epoch time."""
        self.now = 0.0
        """The link's wall clock at the last step (s)."""
        self._bounds = vehicle.airframe.params.input_bounds
        self._text_id = 0  # the id of the last chunked STATUSTEXT

    def snapshot(self) -> Snapshot:
        v = self.vehicle
        s: DspState = v.dsp_state()
        home = v.home
        x, y, _ = home.to_model(s.lat_e7 / 1e7, s.lon_e7 / 1e7, 0.0)
        sth_lo, sth_hi = self._bounds[4]
        throttle = 100.0 * (s.servos[4] - sth_lo) / (sth_hi - sth_lo)
        return Snapshot(
            time_ms=s.dsp_time_ms, lat_e7=s.lat_e7, lon_e7=s.lon_e7,
            alt_amsl_mm=_clamp(home.alt_m * 1e3 + s.alt_mm, -2**31, 2**31 - 1), rel_alt_mm=s.alt_mm,
            north_m=x * 1e-3, east_m=-y * 1e-3, down_m=-s.alt_mm * 1e-3,
            vn=s.v_north_mm_s * 1e-3, ve=s.v_east_mm_s * 1e-3, vd=-s.v_up_mm_s * 1e-3,
            roll=s.roll_rad, pitch=-s.pitch_rad, yaw=-s.yaw_rad,
            rollspeed=s.wx_rad_s, pitchspeed=-s.wy_rad_s, yawspeed=-s.wz_rad_s,
            servos=s.servos, throttle_pct=_clamp(throttle, 0, 100), phase=v.phase, armed=v.armed,
            crashed=v.crashed,
        )

    # -- identity -------------------------------------------------------------------------
    def heartbeat(self, mode: Mode):
        v = self.vehicle
        base, custom = self.flavour.encode_mode(mode, v.armed)
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_HELICOPTER, self.flavour.autopilot, base, custom,
                                             system_status(v), 3)

    def autopilot_version(self):
        f = self.flavour
        encoding = (mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST if f.param_c_cast
                    else mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        uid = 0x4845524F00000000 | self.vehicle.robot_id  # "HERO" and the robot id
        return mav.MAVLink_autopilot_version_message(CAPABILITIES | encoding, f.flight_sw_version, 0, 0, 0,
                                                     self.version_hash, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)

    # -- streamed state ---------------------------------------------------------------------
    def sys_status(self, snap: Snapshot):
        health = sensor_health(self.vehicle) | (mav.MAV_SYS_STATUS_GEOFENCE if self.flavour.geofence_in_sys_status else 0)
        return mav.MAVLink_sys_status_message(SENSORS, SENSORS, health, 0, BATTERY_MV, -1, 100,
                                              0, 0, 0, 0, 0, 0)

    def system_time(self, snap: Snapshot):
        """Wall-clock Unix time (us) and the vehicle's time since boot (ms, simulated)."""
        unix_us = max(0, int((self.now + self.unix_offset_s) * 1e6))
        return mav.MAVLink_system_time_message(unix_us, snap.time_ms)

    def altitude(self, snap: Snapshot):
        """ALTITUDE: AMSL, local (above home), relative; the terrain is flat at home's altitude."""
        amsl = snap.alt_amsl_mm * 1e-3
        rel = snap.rel_alt_mm * 1e-3
        return mav.MAVLink_altitude_message(snap.time_ms * 1000, amsl, amsl, rel, rel, rel, rel)

    def extended_sys_state(self, snap: Snapshot):
        return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, snap.landed_state)

    def wind_cov(self, snap: Snapshot):
        """WIND_COV: the wind the vehicle estimates (see :func:`~protocol.mavlink.health.wind_cov`)."""
        return wind_cov(self.vehicle, snap.time_ms * 1000, snap.alt_amsl_mm * 1e-3)

    def global_position_int(self, snap: Snapshot):
        hdg = _clamp(snap.heading_deg * 100.0, 0, 35999)
        return mav.MAVLink_global_position_int_message(
            snap.time_ms, snap.lat_e7, snap.lon_e7, snap.alt_amsl_mm, snap.rel_alt_mm,
            _clamp(snap.vn * 100, -32768, 32767), _clamp(snap.ve * 100, -32768, 32767),
            _clamp(snap.vd * 100, -32768, 32767), hdg)

    def local_position_ned(self, snap: Snapshot):
        return mav.MAVLink_local_position_ned_message(snap.time_ms, snap.north_m, snap.east_m, snap.down_m,
                                                      snap.vn, snap.ve, snap.vd)

    def attitude(self, snap: Snapshot):
        return mav.MAVLink_attitude_message(snap.time_ms, snap.roll, snap.pitch, snap.yaw, snap.rollspeed,
                                            snap.pitchspeed, snap.yawspeed)

    def gps_raw_int(self, snap: Snapshot):
        """The receiver: its fix with the GPS failure in force; without a fix, no position (zeros) nor velocity."""
        fix = gps_fix(self.vehicle)
        if not fix.has_fix:
            return mav.MAVLink_gps_raw_int_message(snap.time_ms * 1000, fix.fix_type, 0, 0, 0, fix.eph_cm, fix.epv_cm,
                                                   0xFFFF, 0xFFFF, fix.satellites, 0, 0, 0, 0, 0, 0)
        speed = snap.groundspeed
        cog = _clamp(math.degrees(math.atan2(snap.ve, snap.vn)) % 360.0 * 100, 0, 35999) if speed > 0.2 else 0xFFFF
        return mav.MAVLink_gps_raw_int_message(
            snap.time_ms * 1000, fix.fix_type, snap.lat_e7, snap.lon_e7, snap.alt_amsl_mm,
            fix.eph_cm, fix.epv_cm, _clamp(speed * 100, 0, 65534), cog, fix.satellites, snap.alt_amsl_mm,
            fix.h_acc_mm, fix.v_acc_mm, 200, 0, 0)

    def vfr_hud(self, snap: Snapshot):
        return mav.MAVLink_vfr_hud_message(snap.groundspeed, snap.groundspeed, _clamp(snap.heading_deg, 0, 359),
                                           snap.throttle_pct, snap.alt_amsl_mm * 1e-3, -snap.vd)

    def home_position(self, snap: Snapshot | None = None):
        home = self.vehicle.home
        time_us = self.vehicle.dsp_time_ms * 1000
        return mav.MAVLink_home_position_message(
            _clamp(home.lat_deg * 1e7, -900_000_000, 900_000_000),
            _clamp(home.lon_deg * 1e7, -1_800_000_000, 1_800_000_000),
            _clamp(home.alt_m * 1e3, -2**31, 2**31 - 1), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            time_us)

    def battery_status(self, snap: Snapshot):
        cell = BATTERY_MV // BATTERY_CELLS
        voltages = [cell] * BATTERY_CELLS + [0xFFFF] * (10 - BATTERY_CELLS)
        return mav.MAVLink_battery_status_message(0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO,
                                                  0x7FFF, voltages, -1, -1, -1, 100, 0,
                                                  mav.MAV_BATTERY_CHARGE_STATE_OK, [0] * 4, 0, 0)

    def servo_output_raw(self, snap: Snapshot):
        pwm = []
        for value, (lo, hi) in zip(snap.servos, self._bounds):
            pwm.append(_clamp(1000.0 + 1000.0 * (value - lo) / (hi - lo), 0, 0xFFFF))
        return mav.MAVLink_servo_output_raw_message(snap.time_ms * 1000 & 0xFFFFFFFF, 0, *pwm, *([0] * 11))

    @staticmethod
    def mission_current(seq: int, total: int, state: int, in_mission_mode: bool):
        return mav.MAVLink_mission_current_message(seq, total, state, 1 if in_mission_mode else 2)

    def build(self, msg_id: int, snap: Snapshot | None = None):
        """The streamed message ``msg_id`` (see :data:`BUILDERS`) from ``snap`` (None: taken now); None if unknown."""
        builder = BUILDERS.get(msg_id)
        if builder is None:
            return None
        if snap is None:
            snap = self.snapshot()
        return builder(self, snap)

    def statustext(self, severity: int, text: str) -> list:
        """STATUSTEXT of ``text``: one message up to 50 characters, else chunks of 50 sharing an id (1..65535)
        with chunk_seq 0, 1, ... -- the last one shorter than 50, an empty one if the text fills them all."""
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_CHUNK:
            return [mav.MAVLink_statustext_message(severity, data, 0, 0)]
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [data[i:i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")
        chunks = chunks[:256]  # chunk_seq is a uint8
        return [mav.MAVLink_statustext_message(severity, chunk, self._text_id, seq) for seq, chunk in enumerate(chunks)]


BUILDERS = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: TelemetryBuilder.sys_status,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: TelemetryBuilder.extended_sys_state,
    mav.MAVLINK_MSG_ID_WIND_COV: TelemetryBuilder.wind_cov,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: TelemetryBuilder.global_position_int,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: TelemetryBuilder.local_position_ned,
    mav.MAVLINK_MSG_ID_ATTITUDE: TelemetryBuilder.attitude,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: TelemetryBuilder.gps_raw_int,
    mav.MAVLINK_MSG_ID_VFR_HUD: TelemetryBuilder.vfr_hud,
    mav.MAVLINK_MSG_ID_HOME_POSITION: TelemetryBuilder.home_position,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: TelemetryBuilder.battery_status,
    mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: TelemetryBuilder.servo_output_raw,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: TelemetryBuilder.system_time,
    mav.MAVLINK_MSG_ID_ALTITUDE: TelemetryBuilder.altitude,
}
"""Message id -> builder of the messages made from a snapshot (HEARTBEAT and MISSION_CURRENT are the link's)."""
