"""Configuration as data: one TOML file (the successor of the source's dspsim.conf).

Sections and their keys are the fields of the dataclasses that use them, so
every default lives in exactly one place (``sitl --print-config`` prints
them all)::

    [sim]          model, seed, speedup, duration_s, state, kernel
    [dsp]          VehicleConfig: buffer_capacity, period_ms, default_speed_mm_s, ...
    [serial]       SerialSettings: the DSP transport's port and baud
    [mavlink]      MavlinkSettings: endpoints, flavour, signing and ground-station authority
    [recording]    RecordingSettings: file, live viewer
    [model]        HelicopterParams: k1 .. E10, input ranges, servo_alpha, gravity
    [plant]        PlantError: the flown helicopter's factors on [model]'s k1 .. E10 (its parameter error)
    [control]      ControlParams: q, r, kappa
    [guidance]     GuidanceParams: tolerances, corner deviation, take-off height, ...
    [envelope]     EnvelopeParams: cruise speed, accelerations, jerk, climb/descent and yaw rates
    [wind]         WindParams: mean wind, turbulence (model.wind)
    [sensors]      SensorParams: GPS, AHRS, rotor-speed and height sensors (model.sensors)
    [estimator]    EstimatorParams: truth or the Kalman filter, its process noise (model.estimator)
    [failsafe]     FailsafeParams: crash detection, GPS-loss and ground-link-loss failsafes (sitl.core.failsafe)
    [fleet]        FleetSettings: vehicle count, home spacing or list, separation distances

A bad section, key or value raises :class:`ConfigError` whose message names
the key, the value and what is allowed; the command line turns it into exit
status 2.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from model.airframes import AIRFRAMES
from model.estimator import EstimatorParams
from model.params import ControlParams, EnvelopeParams, GuidanceParams, HelicopterParams, PlantError
from model.sensors import SensorParams
from model.wind import WindParams
from protocol.mavlink.names import DEFAULT_FLAVOUR, FLAVOUR_NAMES
from sitl.core.failsafe import FailsafeParams
from sitl.core.vehicle import VehicleConfig
from sitl.runtime.participant import read_user_text

__all__ = ["ConfigError", "SimSettings", "SerialSettings", "MavlinkSettings", "RecordingSettings", "Config",
           "FleetSettings", "load_config", "to_toml", "DEFAULT_HOME", "DEFAULT_MAVLINK_ENDPOINT"]

DEFAULT_HOME = (37.4106, -6.0023, 0.0)
"""Home when none is given: latitude, longitude (deg), altitude (m) -- the protocol's test vectors' site."""


class ConfigError(ValueError):
    """A configuration the simulator cannot run with; the message says what and why."""


KERNELS = ("auto", "python", "compiled")
"""``[sim] kernel``: where the marvin airframe's steps are computed (SimSettings)."""


@dataclass(frozen=True)
class SimSettings:
    """``model``: the airframe (marvin or primitive); ``seed``: of every random
    draw; ``speedup``: 0 for lockstep, else the pace relative to real time;
    ``duration_s``: stop after this much simulated time (0: run until stopped); ``state``: see below;
    ``kernel``: ``auto`` flies the marvin airframe in the compiled kernel (:mod:`model.kernel`) when it
    can be built and holds the configuration, else in Python; ``python`` always in Python (the same
    numbers, slower); ``compiled`` refuses to start without the kernel."""

    model: str = "marvin"
    seed: int = 0
    speedup: float = 1.0
    duration_s: float = 0.0
    state: str = ""
    """A file keeping what ground stations set (MAVLink parameters, the mission) across restarts; "" for none."""
    kernel: str = "auto"

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {list(KERNELS)}, got {self.kernel!r}")
        if self.model not in AIRFRAMES:
            raise ValueError(f"model must be one of {sorted(AIRFRAMES)}, got {self.model!r}")
        if not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be in 0..2^63-1, got {self.seed!r}")
        if not (math.isfinite(self.speedup) and 0 <= self.speedup <= 10000):
            raise ValueError(f"speedup must be 0 (lockstep) or a factor up to 10000, got {self.speedup!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s >= 0):
            raise ValueError(f"duration_s must be >= 0 (0 = until stopped), got {self.duration_s!r}")


@dataclass(frozen=True)
class SerialSettings:
    """``port``: a device path, or ``pty`` to create a pseudo-terminal; ``baud``."""

    port: str = "pty"
    baud: int = 115200

    def __post_init__(self) -> None:
        if not self.port:
            raise ValueError("port must be a device path or 'pty'")
        if not 50 <= self.baud <= 4_000_000:
            raise ValueError(f"baud must be in 50..4000000, got {self.baud!r}")


DEFAULT_MAVLINK_ENDPOINT = "udp:127.0.0.1:14550"
"""Where ``sitl --transport mavlink`` sends when no endpoint is given: a ground station on this machine."""


@dataclass(frozen=True)
class MavlinkSettings:
    """The MAVLink transport: ``endpoints`` (``udp:HOST:PORT``, ``udpin:``, ``tcpin:``, ``tcp:``,
    or a serial device[:baud]; parsed and checked by the transport) and the autopilot
    ``flavour`` whose heartbeat, modes and parameter names it follows; who has command authority
    (``signing_key``, ``signing_trusted``, ``gcs``, ``gcs_sysids``: see protocol/mavlink/authority.py)."""

    endpoints: tuple[str, ...] = (DEFAULT_MAVLINK_ENDPOINT,)
    flavour: str = DEFAULT_FLAVOUR
    signing_key: str = ""
    """A key file ("" for none): 64 hex digits, or a passphrase (SHA-256, as MAVProxy's ``signing key``)."""
    signing_trusted: tuple[str, ...] = ()
    """Endpoints (as written in ``endpoints``) over which SETUP_SIGNING may set or change the key."""
    gcs: tuple[str, ...] = ()
    """Without a key: the ground stations (ADDR or ADDR:PORT) with authority; empty: everyone."""
    gcs_sysids: tuple[int, ...] = ()
    """The system ids with authority; empty: any."""

    def __post_init__(self) -> None:
        if not self.endpoints:
            raise ValueError("endpoints must name at least one endpoint, e.g. " + DEFAULT_MAVLINK_ENDPOINT)
        if not all(isinstance(e, str) and e for e in self.endpoints):
            raise ValueError(f"endpoints must be non-empty strings, got {self.endpoints!r}")
        if not all(isinstance(i, int) and 1 <= i <= 255 for i in self.gcs_sysids):
            raise ValueError(f"gcs_sysids must be system ids 1..255, got {self.gcs_sysids!r}")
        if self.flavour not in FLAVOUR_NAMES:
            raise ValueError(f"flavour must be one of {', '.join(FLAVOUR_NAMES)}, got {self.flavour!r}")


@dataclass(frozen=True)
class RecordingSettings:
    """Recording: ``path`` of an .rrd file ("" for none), ``spawn`` a live Rerun viewer,
    ``connect`` to a running viewer at this address ("" for none)."""

    path: str = ""
    spawn: bool = False
    connect: str = ""

    @property
    def enabled(self) -> bool:
        """Whether anything is to be recorded or streamed."""
        return bool(self.path or self.spawn or self.connect)


@dataclass(frozen=True)
class FleetSettings:
    """Several vehicles on one clock (``sitl --count N``).

    ``count``: vehicles (robot ids ``--id``, ``--id`` + 1, ...); ``spacing_m``: their homes
    lie on a line towards the East, this far apart, starting at ``--home``; ``homes``: or
    listed explicitly as ``[lat, lon, alt, lat, lon, alt, ...]`` (deg, deg, m), one triple per
    vehicle; ``near_miss_m`` and ``collision_m``: rotor-hub distances below which two vehicles
    are a near miss and a collision (the default collision distance is MARVIN's rotor
    diameter, 1.8 m: the discs touch).
    """

    count: int = 1
    spacing_m: float = 10.0
    homes: tuple[float, ...] = ()
    near_miss_m: float = 5.0
    collision_m: float = 1.8

    def __post_init__(self) -> None:
        if not 1 <= self.count <= 255:
            raise ValueError(f"count must be 1..255 vehicles, got {self.count!r}")
        if not (math.isfinite(self.spacing_m) and self.spacing_m >= 0):
            raise ValueError(f"spacing_m must be a finite distance >= 0, got {self.spacing_m!r}")
        if self.homes:
            if len(self.homes) != 3 * self.count:
                raise ValueError(f"homes must list {self.count} [lat, lon, alt] triples "
                                 f"({3 * self.count} numbers) for count = {self.count}, got {len(self.homes)}")
            if not all(math.isfinite(v) for v in self.homes):
                raise ValueError(f"homes must be finite numbers, got {self.homes!r}")
        if not (math.isfinite(self.collision_m) and self.collision_m > 0):
            raise ValueError(f"collision_m must be > 0, got {self.collision_m!r}")
        if not (math.isfinite(self.near_miss_m) and self.near_miss_m >= self.collision_m):
            raise ValueError(f"near_miss_m must be >= collision_m ({self.collision_m:g}), got {self.near_miss_m!r}")


@dataclass(frozen=True)
class Config:
    """Everything the simulator is configured with."""

    sim: SimSettings = field(default_factory=SimSettings)
    dsp: VehicleConfig = field(default_factory=VehicleConfig)
    serial: SerialSettings = field(default_factory=SerialSettings)
    mavlink: MavlinkSettings = field(default_factory=MavlinkSettings)
    recording: RecordingSettings = field(default_factory=RecordingSettings)
    model: HelicopterParams = field(default_factory=HelicopterParams)
    plant: PlantError = field(default_factory=PlantError)
    control: ControlParams = field(default_factory=ControlParams)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    envelope: EnvelopeParams = field(default_factory=EnvelopeParams)
    wind: WindParams = field(default_factory=WindParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)
    fleet: FleetSettings = field(default_factory=FleetSettings)

    @property
    def period_s(self) -> float:
        return self.dsp.period_ms / 1000.0

    def override(self, section: str, **values: Any) -> "Config":
        """A copy with some keys of one section replaced (validated like the file; an error names
        the command line)."""
        return self.override_as("command line", section, **values)

    def override_as(self, source: str, section: str, **values: Any) -> "Config":
        """As :meth:`override`, an error naming ``source`` (e.g. a campaign run's draw)."""
        current = getattr(self, section)
        merged = {f.name: getattr(current, f.name) for f in fields(current)}
        merged.update(values)
        return replace(self, **{section: _build(section, type(current), merged, source)})

    def override_from_toml(self, section: str, table: dict, source: str) -> "Config":
        """A copy with the keys of ``table`` (TOML values, e.g. a campaign's ``[config.set]``) set in
        one section, each key checked and each value coerced as a file's are (``source`` names them)."""
        current = getattr(self, section)
        merged = {f.name: getattr(current, f.name) for f in fields(current)}
        merged.update(_values(section, table, source))
        return replace(self, **{section: _build(section, type(current), merged, source)})


_SECTIONS = {f.name: f for f in fields(Config)}


def _default_of(f) -> Any:
    if f.default is not MISSING:
        return f.default
    return f.default_factory()  # type: ignore[misc]


def _coerce(section: str, key: str, value: Any, default: Any, annotation: str = "") -> Any:
    where = f"[{section}] {key} = {value!r}"
    if annotation in ("tuple[str, ...]", "tuple[int, ...]"):  # lists that may default to empty
        kind = str if annotation == "tuple[str, ...]" else int
        if isinstance(value, list) and all(isinstance(v, kind) and not isinstance(v, bool) for v in value):
            return tuple(value)
        raise ConfigError(f"{where}: expected a list of {'strings' if kind is str else 'integers'}")
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected true or false")
    if isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{where}: expected an integer")
    if isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise ConfigError(f"{where}: expected a number")
    if isinstance(default, str):
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where}: expected a string")
    if isinstance(default, tuple) and default and isinstance(default[0], str):
        if isinstance(value, list) and all(isinstance(v, str) for v in value):
            return tuple(value)
        raise ConfigError(f"{where}: expected a list of strings")
    if isinstance(default, tuple):
        if isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            return tuple(float(v) for v in value)
        raise ConfigError(f"{where}: expected a list of {len(default)} numbers")
    return value  # pragma: no cover - every field has one of the types above


def _build(section: str, cls, values: dict, source: str):
    try:
        return cls(**values)
    except ValueError as exc:
        raise ConfigError(f"{source}: [{section}] {exc}") from None


def _values(section: str, table: Any, source: str) -> dict:
    """The keys of a section's TOML table checked and their values coerced (ConfigError naming the key)."""
    cls = _SECTIONS[section].default_factory  # type: ignore[attr-defined]
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [{section}] must be a table of keys, got {table!r}")
    known = {f.name: f for f in fields(cls)}
    values = {}
    for key, value in table.items():
        if key not in known:
            raise ConfigError(f"{source}: [{section}] unknown key {key!r}; allowed keys: "
                              + ", ".join(known))
        values[key] = _coerce(section, key, value, _default_of(known[key]), str(known[key].type))
    return values


def _section(section: str, table: Any, source: str):
    cls = _SECTIONS[section].default_factory  # type: ignore[attr-defined]
    return _build(section, cls, _values(section, table, source), source)


def load_config(path: str | Path | None) -> Config:
    """The configuration in ``path`` (None: the defaults)."""
    if path is None:
        return Config()
    path = Path(path)
    text = read_user_text(path, "configuration file", "a TOML configuration", ConfigError)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    parts = {}
    for section, table in data.items():
        if section == "disturbance":
            raise ConfigError(f"{path}: [disturbance] is gone: white-noise gusts became [wind] turbulence "
                              "and the reported-state noise became [sensors] (see sitl --print-config)")
        if section not in _SECTIONS:
            raise ConfigError(f"{path}: unknown section [{section}]; allowed sections: "
                              + ", ".join(_SECTIONS))
        parts[section] = _section(section, table, str(path))
    return Config(**parts)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        # a TOML basic string: JSON's escapes are TOML's, but for DEL, which TOML wants escaped too
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def to_toml(config: Config) -> str:
    """The whole configuration as TOML that :func:`load_config` reads back identically."""
    lines = []
    for section in _SECTIONS:
        part = getattr(config, section)
        lines.append(f"[{section}]")
        for f in fields(part):
            lines.append(f"{f.name} = {_toml_value(getattr(part, f.name))}")
        lines.append("")
    return "\n".join(lines)
