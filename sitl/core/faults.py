"""Injected failures: what can fail, how, and which health bit reports it.

One API for every way of injecting (the console, a scenario file, MAVLink's
``MAV_CMD_INJECT_FAILURE``, a fleet campaign): build a :class:`Failure` and
hand it to ``Vehicle.inject_failure``; ``Vehicle.clear_failure`` /
``clear_failures`` end it. The vocabulary follows PX4's failure injection
(a *unit* that fails and a *type* of failure) for the parts a helicopter of
this kind has:

==================  ==========================  ==============================================
unit                types                        effect
==================  ==========================  ==============================================
gps                 off, stuck, noisy            no fix / the last fix repeated / noise x factor
attitude_sensor     off                          no attitude or rate readings
rotor_speed_sensor  off                          no rotor-speed readings
servo N (1..5)      stuck, slow                  the servo stays put / lags ``slow_alpha``
tail_rotor          off                          no tail-rotor thrust
engine              off                          throttle without effect: the rotor spins down
ground_link         off (optionally for T s)     every transport drops everything, both ways
==================  ==========================  ==============================================

Servos are numbered as the DSP's servos group: 1 collective, 2 cyclic x,
3 cyclic y, 4 tail rotor, 5 throttle. Each failure sets one bit of the DSP's
health group (``dsp-protocol.md``, "Health faults"): :class:`HealthBit`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from model.helicopter import ActuatorFaults
from model.sensors import GpsFault, SensorFaults

__all__ = ["FailureUnit", "FailureType", "Failure", "HealthBit", "UnsupportedFailure", "FaultSet",
           "SUPPORTED", "SERVO_NAMES", "Px4Request", "from_px4"]


class FailureUnit(str, enum.Enum):
    GPS = "gps"
    ATTITUDE_SENSOR = "attitude_sensor"
    ROTOR_SPEED_SENSOR = "rotor_speed_sensor"
    SERVO = "servo"
    TAIL_ROTOR = "tail_rotor"
    ENGINE = "engine"
    GROUND_LINK = "ground_link"


class FailureType(str, enum.Enum):
    OFF = "off"
    STUCK = "stuck"
    NOISY = "noisy"
    SLOW = "slow"


SUPPORTED: dict[FailureUnit, frozenset[FailureType]] = {
    FailureUnit.GPS: frozenset({FailureType.OFF, FailureType.STUCK, FailureType.NOISY}),
    FailureUnit.ATTITUDE_SENSOR: frozenset({FailureType.OFF}),
    FailureUnit.ROTOR_SPEED_SENSOR: frozenset({FailureType.OFF}),
    FailureUnit.SERVO: frozenset({FailureType.STUCK, FailureType.SLOW}),
    FailureUnit.TAIL_ROTOR: frozenset({FailureType.OFF}),
    FailureUnit.ENGINE: frozenset({FailureType.OFF}),
    FailureUnit.GROUND_LINK: frozenset({FailureType.OFF}),
}
"""The failure types each unit supports; anything else is :class:`UnsupportedFailure`."""

SERVO_NAMES = ("collective", "cyclic x", "cyclic y", "tail rotor", "throttle")
"""Servos 1..5, in the order of the DSP's servos group (INPUT_NAMES)."""


class HealthBit(enum.IntEnum):
    """Bits of the health group's ``faults`` (``dsp-protocol.md``)."""

    GPS = 0
    ATTITUDE_SENSOR = 1
    ROTOR_SPEED_SENSOR = 2
    SERVO_COLLECTIVE = 3
    SERVO_CYCLIC_X = 4
    SERVO_CYCLIC_Y = 5
    TAIL_ROTOR = 6
    """The tail-rotor servo, or the tail rotor itself."""
    SERVO_THROTTLE = 7
    ENGINE = 8
    GROUND_LINK = 9
    CRASHED = 10


class UnsupportedFailure(ValueError):
    """A unit/type/instance combination this helicopter cannot fail that way (MAVLink: UNSUPPORTED)."""


@dataclass(frozen=True)
class Failure:
    """One failure to inject: ``unit`` fails with ``type``; ``instance`` is the servo (1..5), else 0.

    ``duration_s`` (ground link only): the link comes back by itself after
    that many simulated seconds (None: until cleared).
    """

    unit: FailureUnit
    type: FailureType = FailureType.OFF
    instance: int = 0
    duration_s: float | None = None

    def __post_init__(self) -> None:
        if self.type not in SUPPORTED[self.unit]:
            allowed = ", ".join(sorted(t.value for t in SUPPORTED[self.unit]))
            raise UnsupportedFailure(f"{self.unit.value} cannot fail {self.type.value!r} (it can: {allowed})")
        if self.unit is FailureUnit.SERVO:
            if not 1 <= self.instance <= 5:
                raise UnsupportedFailure(f"servo {self.instance}: servos are 1..5 "
                                         "(collective, cyclic x, cyclic y, tail rotor, throttle)")
        elif self.instance != 0:
            raise UnsupportedFailure(f"{self.unit.value} has one instance (0), got {self.instance}")
        if self.duration_s is not None:
            if self.unit is not FailureUnit.GROUND_LINK:
                raise UnsupportedFailure("only a ground-link loss takes a duration")
            if not (math.isfinite(self.duration_s) and self.duration_s > 0):
                raise UnsupportedFailure(f"duration must be > 0 s, got {self.duration_s!r}")

    @property
    def key(self) -> tuple[FailureUnit, int]:
        """What the failure is of: a new one of the same key replaces it."""
        return self.unit, self.instance

    @property
    def bit(self) -> HealthBit:
        if self.unit is FailureUnit.SERVO:
            return HealthBit(HealthBit.SERVO_COLLECTIVE + self.instance - 1)
        return HealthBit[self.unit.name]

    def describe(self) -> str:
        what = f"servo {self.instance} ({SERVO_NAMES[self.instance - 1]})" if self.unit is FailureUnit.SERVO \
            else self.unit.value.replace("_", " ")
        extra = f" for {self.duration_s:g} s" if self.duration_s is not None else ""
        return f"{what} {self.type.value}{extra}"


class FaultSet:
    """The failures in force, and what they mean for the plant, the sensors and the health group."""

    def __init__(self) -> None:
        self.active: dict[tuple[FailureUnit, int], Failure] = {}

    def has(self, unit: FailureUnit) -> bool:
        return any(key[0] is unit for key in self.active)

    def health_bits(self) -> int:
        """The failures as the health group's ``faults`` (without the crash bit, which the vehicle owns)."""
        bits = 0
        for failure in self.active.values():
            bits |= 1 << failure.bit
        return bits

    def actuators(self) -> ActuatorFaults:
        servos = [f for f in self.active.values() if f.unit is FailureUnit.SERVO]
        return ActuatorFaults(
            stuck=frozenset(f.instance - 1 for f in servos if f.type is FailureType.STUCK),
            slow=frozenset(f.instance - 1 for f in servos if f.type is FailureType.SLOW),
            tail_rotor_lost=(FailureUnit.TAIL_ROTOR, 0) in self.active,
            engine_out=(FailureUnit.ENGINE, 0) in self.active,
        )

    def sensors(self) -> SensorFaults:
        gps = self.active.get((FailureUnit.GPS, 0))
        mode = GpsFault.NONE if gps is None else {FailureType.OFF: GpsFault.LOST, FailureType.STUCK: GpsFault.FROZEN,
                                                 FailureType.NOISY: GpsFault.NOISY}[gps.type]
        return SensorFaults(gps=mode, attitude=(FailureUnit.ATTITUDE_SENSOR, 0) in self.active,
                            rotor_speed=(FailureUnit.ROTOR_SPEED_SENSOR, 0) in self.active)


# -- PX4's failure injection (MAV_CMD_INJECT_FAILURE) --------------------------------------------

_PX4_UNITS = {
    0: FailureUnit.ATTITUDE_SENSOR,  # FAILURE_UNIT_SENSOR_GYRO
    1: FailureUnit.ATTITUDE_SENSOR,  # FAILURE_UNIT_SENSOR_ACCEL
    2: FailureUnit.ATTITUDE_SENSOR,  # FAILURE_UNIT_SENSOR_MAG (the AHRS's heading)
    4: FailureUnit.GPS,  # FAILURE_UNIT_SENSOR_GPS
    101: FailureUnit.ENGINE,  # FAILURE_UNIT_SYSTEM_MOTOR: instance 1 the engine, 2 the tail rotor
    102: FailureUnit.SERVO,  # FAILURE_UNIT_SYSTEM_SERVO: instance 1..5
    105: FailureUnit.GROUND_LINK,  # FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL
}
_PX4_TYPES = {1: FailureType.OFF, 2: FailureType.STUCK, 3: FailureType.NOISY, 4: FailureType.NOISY,
              5: FailureType.SLOW}
"""FAILURE_TYPE_OFF, _STUCK, _GARBAGE and _WRONG (both noise here), _SLOW; 0 (_OK) clears."""


@dataclass(frozen=True)
class Px4Request:
    """What a ``MAV_CMD_INJECT_FAILURE`` asks: inject ``failure``, or (``failure`` None) clear ``unit``/``instance``."""

    unit: FailureUnit
    instance: int
    failure: Failure | None


def from_px4(unit: int, failure_type: int, instance: int) -> Px4Request:
    """Translate PX4's (failure_unit, failure_type, instance) -- params 1..3 of the command, as
    MAVSDK's failure plugin sends them -- into this helicopter's failure; :class:`UnsupportedFailure`
    for a unit, type or instance it does not have (the command's answer is then UNSUPPORTED).

    Instance 0 means "all" in PX4: accepted where there is one (sensors, the link, the engine).
    """
    try:
        ours = _PX4_UNITS[int(unit)]
    except KeyError:
        raise UnsupportedFailure(f"failure unit {unit} does not exist on this helicopter") from None
    instance = int(instance)
    if ours is FailureUnit.ENGINE:
        if instance not in (0, 1, 2):
            raise UnsupportedFailure(f"motor {instance}: 1 is the engine, 2 the tail rotor")
        ours, instance = (FailureUnit.TAIL_ROTOR, 0) if instance == 2 else (FailureUnit.ENGINE, 0)
    elif ours is FailureUnit.SERVO:
        if not 1 <= instance <= 5:
            raise UnsupportedFailure(f"servo {instance}: servos are 1..5 (0, all of them, is not supported)")
    elif instance not in (0, 1):
        raise UnsupportedFailure(f"{ours.value} has one instance, got {instance}")
    else:
        instance = 0
    if int(failure_type) == 0:
        return Px4Request(ours, instance, None)
    try:
        kind = _PX4_TYPES[int(failure_type)]
    except KeyError:
        raise UnsupportedFailure(f"failure type {failure_type} is not supported") from None
    return Px4Request(ours, instance, Failure(ours, kind, instance))
