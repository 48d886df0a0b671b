"""Autopilot flavours: the semantics ground stations hard-code for PX4, ArduPilot or a generic autopilot.

Clients read the heartbeat's ``autopilot`` field and then assume that
autopilot's custom-mode numbering, parameter names and command conventions,
so the vehicle speaks the one chosen with ``--flavour``:

=================  ======================  ======================  =======================
                   ``px4`` (default)       ``ardupilot``           ``generic``
=================  ======================  ======================  =======================
autopilot          MAV_AUTOPILOT_PX4       ARDUPILOTMEGA           MAV_AUTOPILOT_GENERIC
custom mode        main << 16 | sub << 24  ArduCopter mode number  as px4 (what MAVSDK and
                                                                   pymavlink assume)
hold               AUTO / LOITER           LOITER (5)              AUTO / LOITER
mission            AUTO / MISSION          AUTO (3)                AUTO / MISSION
take-off           AUTO / TAKEOFF          GUIDED (4)              AUTO / TAKEOFF
land, RTL          AUTO / LAND, AUTO / RTL LAND (9), RTL (6)       AUTO / LAND, AUTO / RTL
go to (reposition) AUTO / LOITER           GUIDED (4)              AUTO / LOITER
after a take-off   hold                    stays guided            hold
take-off altitude  MIS_TAKEOFF_ALT (m)     PILOT_TKOFF_ALT (cm)    MIS_TAKEOFF_ALT (m)
cruise speed       MPC_XY_CRUISE (m/s)     WPNAV_SPEED (cm/s)      MPC_XY_CRUISE (m/s)
return altitude    RTL_RETURN_ALT (m)      RTL_ALT (cm)            RTL_RETURN_ALT (m)
arming checks      --                      ARMING_CHECK            --
SYS_STATUS fence   --                      present, healthy        --
NAV_TAKEOFF alt    above mean sea level    above home              above home
take-off command   any mode, arms itself   guided mode, armed      any mode, arms itself
mission seq 0      first item              home slot, never flown  first item
mission start on   implicit take-off       refused without a       implicit take-off
the ground                                 NAV_TAKEOFF item
param encoding     bytewise                C cast                  bytewise
=================  ======================  ======================  =======================

``generic`` also sets the standard base-mode flags (AUTO for mission,
return and landing, GUIDED for hold) and understands a DO_SET_MODE without
the custom-mode flag by those flags. Every flavour accepts
MAV_CMD_DO_SET_STANDARD_MODE. Modes the helicopter has no equivalent for
(manual, stabilised, acro, position control, offboard, ...) are refused.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from .dialect import mavlink as mav
from .names import FLAVOUR_NAMES

__all__ = ["Mode", "Flavour", "FLAVOURS", "get_flavour", "PX4", "ARDUPILOT", "GENERIC",
           "COPTER_MODES", "PX4_MAIN_AUTO", "PX4_SUB"]


class Mode(str, enum.Enum):
    """What the vehicle is doing, as far as MAVLink modes are concerned."""

    HOLD = "hold"
    """Hover where it is (the DSP's hover flag); a paused mission keeps its place."""
    MISSION = "mission"
    """Fly the stored mission."""
    TAKEOFF = "takeoff"
    """Climb to the take-off altitude."""
    LAND = "land"
    """Land where it is."""
    RTL = "rtl"
    """Fly home at the current altitude, then land."""
    GUIDED = "guided"
    """Go to a commanded point (DO_REPOSITION) and hover there."""


PX4_MAIN_AUTO = 4
PX4_SUB = {Mode.TAKEOFF: 2, Mode.HOLD: 3, Mode.MISSION: 4, Mode.RTL: 5, Mode.LAND: 6, Mode.GUIDED: 3}
"""PX4 AUTO sub-modes (px4_custom_mode.h); a reposition flies in AUTO_LOITER."""
_PX4_SUB_TO_MODE = {1: Mode.HOLD, 2: Mode.TAKEOFF, 3: Mode.HOLD, 4: Mode.MISSION, 5: Mode.RTL, 6: Mode.LAND}

COPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
                "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
                "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
                "SMART_RTL": 21, "FLOWHOLD": 22, "FOLLOW": 23, "ZIGZAG": 24, "SYSTEMID": 25,
                "AUTOROTATE": 26, "AUTO_RTL": 27}
"""ArduCopter's mode numbers (the ardupilotmega COPTER_MODE enum)."""
_COPTER_OF = {Mode.HOLD: 5, Mode.MISSION: 3, Mode.TAKEOFF: 4, Mode.LAND: 9, Mode.RTL: 6, Mode.GUIDED: 4}
_COPTER_TO_MODE = {3: Mode.MISSION, 4: Mode.GUIDED, 5: Mode.HOLD, 6: Mode.RTL, 9: Mode.LAND}

_STANDARD_MODES = {1: Mode.HOLD, 5: Mode.RTL, 6: Mode.MISSION, 7: Mode.LAND, 8: Mode.TAKEOFF}
"""MAV_STANDARD_MODE values (POSITION_HOLD, SAFE_RECOVERY, MISSION, LAND, TAKEOFF) -> Mode."""

_AUTO_FLAGS = (mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
               | mav.MAV_MODE_FLAG_STABILIZE_ENABLED)


@dataclass(frozen=True)
class Flavour:
    """One autopilot's conventions (see the module docstring for the table)."""

    name: str
    autopilot: int
    takeoff_param: str
    takeoff_param_scale: float
    """Parameter units per metre (1 for m, 100 for cm)."""
    cruise_param: str
    cruise_param_scale: float
    """Parameter units per m/s."""
    takeoff_command_amsl: bool
    """NAV_TAKEOFF's param7 (COMMAND_LONG) is above mean sea level, not above home."""
    takeoff_needs_guided_and_armed: bool
    after_takeoff: Mode
    mission_home_slot: bool
    """Mission item 0 is the home position, stored but never flown (ArduPilot)."""
    mission_needs_takeoff_item: bool
    """Starting a mission on the ground needs a NAV_TAKEOFF item (ArduPilot: "Missing Takeoff Cmd")."""
    param_c_cast: bool
    """Integer parameters travel C-cast to float (ArduPilot), not byte-wise (PX4)."""
    ack_set_mode_message: bool
    """Answer the SET_MODE message with a COMMAND_ACK (ArduPilot does)."""
    flight_sw_version: int
    return_alt_param: str = "RTL_RETURN_ALT"
    return_alt_param_scale: float = 1.0
    """Parameter units per metre."""
    return_alt_param_int: bool = False
    """The return altitude is an integer parameter (ArduPilot's RTL_ALT is an int32 in cm)."""
    arming_check_param: bool = False
    """The flavour has ArduPilot's ARMING_CHECK (MAVProxy's ``arm check`` reads it)."""
    geofence_in_sys_status: bool = False
    """SYS_STATUS reports the geofence present, enabled and healthy (ArduPilot does; MAVProxy checks it)."""
    initial_mode: Mode = Mode.HOLD

    # -- heartbeat ---------------------------------------------------------------
    def encode_mode(self, mode: Mode, armed: bool) -> tuple[int, int]:
        """``(base_mode, custom_mode)`` of the heartbeat for ``mode``."""
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
        if armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if self.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
            if mode is not Mode.HOLD:
                base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
            if mode in (Mode.MISSION, Mode.RTL, Mode.LAND):
                base |= mav.MAV_MODE_FLAG_AUTO_ENABLED
            return base, _COPTER_OF[mode]
        base |= _AUTO_FLAGS
        if self.autopilot == mav.MAV_AUTOPILOT_GENERIC and mode in (Mode.HOLD, Mode.GUIDED):
            base &= ~mav.MAV_MODE_FLAG_AUTO_ENABLED
        return base, (PX4_MAIN_AUTO << 16) | (PX4_SUB[mode] << 24)

    def decode_mode(self, base_mode: float, custom_main: float, custom_sub: float = 0.0) -> Mode | None:
        """The mode DO_SET_MODE's (param1, param2, param3) ask for, or None if unknown or unsupported.

        PX4 encodings: param2 is the main mode and param3 the sub-mode; or
        param2 is the whole 32-bit custom mode (as the SET_MODE message carries it).
        """
        if not all(math.isfinite(v) for v in (base_mode, custom_main, custom_sub)):
            return None
        base, main, sub = int(base_mode), int(custom_main), int(custom_sub)
        if not base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            if self.autopilot != mav.MAV_AUTOPILOT_GENERIC:
                return None
            if base & mav.MAV_MODE_FLAG_AUTO_ENABLED:
                return Mode.MISSION
            if base & mav.MAV_MODE_FLAG_GUIDED_ENABLED:
                return Mode.HOLD
            return None
        if self.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return _COPTER_TO_MODE.get(main)
        if main > 0xFF:  # the 32-bit custom mode in one number
            main, sub = (main >> 16) & 0xFF, (main >> 24) & 0xFF
        if main != PX4_MAIN_AUTO:
            return None
        return _PX4_SUB_TO_MODE.get(sub)

    def decode_custom_mode(self, base_mode: int, custom_mode: int) -> Mode | None:
        """The mode the SET_MODE message (base_mode, 32-bit custom_mode) asks for."""
        if self.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return self.decode_mode(base_mode, custom_mode)
        if base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self.decode_mode(base_mode, (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        return self.decode_mode(base_mode, 0)

    @staticmethod
    def decode_standard_mode(standard_mode: float) -> Mode | None:
        """The mode MAV_CMD_DO_SET_STANDARD_MODE's param1 asks for."""
        if not math.isfinite(standard_mode):
            return None
        return _STANDARD_MODES.get(int(standard_mode))

    def mode_name(self, mode: Mode) -> str:
        """The name this flavour's ground stations show for ``mode``."""
        if self.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
            number = _COPTER_OF[mode]
            return next(name for name, value in COPTER_MODES.items() if value == number)
        return {Mode.HOLD: "LOITER", Mode.GUIDED: "LOITER"}.get(mode, mode.name)

    # -- NAV_TAKEOFF ---------------------------------------------------------------
    def takeoff_height_m(self, altitude_m: float, frame: int | None, home_alt_m: float) -> float | None:
        """The height above home NAV_TAKEOFF's altitude means; None for NaN (use the parameter).

        ``frame`` is the COMMAND_INT or mission item frame; None for
        COMMAND_LONG, whose altitude follows the flavour's convention. An
        infinite altitude stays infinite (no height: the take-off refuses it).
        """
        if math.isnan(altitude_m):
            return None
        if frame is None:
            amsl = self.takeoff_command_amsl
        else:
            amsl = frame in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
        return altitude_m - home_alt_m if amsl else altitude_m


PX4 = Flavour(
    name="px4", autopilot=mav.MAV_AUTOPILOT_PX4,
    takeoff_param="MIS_TAKEOFF_ALT", takeoff_param_scale=1.0,
    cruise_param="MPC_XY_CRUISE", cruise_param_scale=1.0,
    takeoff_command_amsl=True, takeoff_needs_guided_and_armed=False, after_takeoff=Mode.HOLD,
    mission_home_slot=False, mission_needs_takeoff_item=False, param_c_cast=False,
    ack_set_mode_message=False, flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | 255,
)
ARDUPILOT = Flavour(
    name="ardupilot", autopilot=mav.MAV_AUTOPILOT_ARDUPILOTMEGA,
    takeoff_param="PILOT_TKOFF_ALT", takeoff_param_scale=100.0,
    cruise_param="WPNAV_SPEED", cruise_param_scale=100.0,
    takeoff_command_amsl=False, takeoff_needs_guided_and_armed=True, after_takeoff=Mode.GUIDED,
    mission_home_slot=True, mission_needs_takeoff_item=True, param_c_cast=True,
    ack_set_mode_message=True, flight_sw_version=(4 << 24) | (5 << 16) | (0 << 8) | 255,
    return_alt_param="RTL_ALT", return_alt_param_scale=100.0, return_alt_param_int=True, arming_check_param=True, geofence_in_sys_status=True,
    initial_mode=Mode.HOLD,
)
GENERIC = Flavour(
    name="generic", autopilot=mav.MAV_AUTOPILOT_GENERIC,
    takeoff_param="MIS_TAKEOFF_ALT", takeoff_param_scale=1.0,
    cruise_param="MPC_XY_CRUISE", cruise_param_scale=1.0,
    takeoff_command_amsl=False, takeoff_needs_guided_and_armed=False, after_takeoff=Mode.HOLD,
    mission_home_slot=False, mission_needs_takeoff_item=False, param_c_cast=False,
    ack_set_mode_message=False, flight_sw_version=(0 << 24) | (1 << 16) | (0 << 8) | 255,
)

FLAVOURS = {f.name: f for f in (PX4, ARDUPILOT, GENERIC)}
if tuple(FLAVOURS) != FLAVOUR_NAMES:  # pragma: no cover - a flavour added in one place only
    raise ImportError(f"protocol.mavlink.names.FLAVOUR_NAMES {FLAVOUR_NAMES} != the flavours {tuple(FLAVOURS)}")


def get_flavour(name: str) -> Flavour:
    """The flavour called ``name`` (px4, ardupilot, generic)."""
    try:
        return FLAVOURS[name]
    except KeyError:
        raise ValueError(f"unknown flavour {name!r}; choose one of {sorted(FLAVOURS)}") from None
