"""``sitl --count N``: the fleet's command line -- per-vehicle transport settings and the run.

Each vehicle gets its own transport instance, built by the transport's own
``make_transport(settings)`` from settings computed here:

* MAVLink ``udp:HOST:PORT`` (and ``tcp:``): the same ground station for every
  vehicle; they tell themselves apart by system id (= robot id), so
  QGroundControl shows N vehicles on one link (ArduPilot's ``--auto-sysid``);
* MAVLink ``udpin:HOST:PORT`` and ``tcpin:HOST:PORT``: vehicle ``k`` listens on
  ``PORT + k`` (PX4's multi-vehicle convention: instance ``k`` on 14540 + k); port 0
  stays 0 (the system picks one per vehicle);
* a serial MAVLink device cannot be shared and is refused;
* DSP ``--port pty``: one pseudo-terminal per vehicle, printed with its robot id;
  a serial device is refused (one line cannot carry N DSPs).
"""

from __future__ import annotations

import functools
import logging
import sys
from dataclasses import replace

from model.units import Home
from sitl.runtime.config import Config, MavlinkSettings, SerialSettings
from sitl.runtime.participant import UserError, acting_for
from sitl.runtime.stop_signals import stop_on_signals
from sitl.runtime.transports import make_transport

__all__ = ["run_fleet", "vehicle_config", "vehicle_mavlink_settings", "vehicle_serial_settings"]

log = logging.getLogger("sitl")


def _announce_robot(robot_id: int, path: str) -> None:
    print(f"robot {robot_id} DSP pseudo-terminal: {path}", flush=True)


def vehicle_mavlink_settings(settings: MavlinkSettings, index: int) -> MavlinkSettings:
    """The ``[mavlink]`` settings of fleet vehicle ``index`` (0-based): listening ports offset by ``index``."""
    from protocol.mavlink.endpoints import parse_endpoint

    endpoints = []
    for text in settings.endpoints:
        ep = parse_endpoint(text)
        if ep.kind == "serial":
            raise UserError(f"endpoint {text}: a serial device cannot be shared by the vehicles of a fleet; "
                            "use udp:, udpin:, tcpin: or tcp:")
        if ep.listening and ep.port != 0:
            port = ep.port + index
            if port > 65535:
                raise UserError(f"endpoint {text}: vehicle {index + 1} would listen on port {port} (> 65535)")
            ep = replace(ep, port=port)
        endpoints.append(str(ep))
    return replace(settings, endpoints=tuple(endpoints))


def vehicle_serial_settings(settings: SerialSettings, index: int) -> SerialSettings:
    """The ``[serial]`` settings of fleet vehicle ``index``: a pseudo-terminal each."""
    if settings.port != "pty":
        raise UserError(f"--port {settings.port}: a fleet's DSP links are pseudo-terminals, one per vehicle; "
                        "use --port pty")
    return settings


def vehicle_config(name: str, config: Config, index: int) -> Config:
    """``config`` with transport ``name``'s section as fleet vehicle ``index`` uses it."""
    if name == "mavlink":
        return replace(config, mavlink=vehicle_mavlink_settings(config.mavlink, index))
    if name == "dsp":
        return replace(config, serial=vehicle_serial_settings(config.serial, index))
    return config


def run_fleet(args, config: Config, home: Home, gain_table) -> int:
    """Build and run the fleet ``config.fleet`` describes behind ``args.transport``; exit status."""
    from sitl.runtime.clock import make_clock
    from sitl.runtime.console import Console
    from sitl.runtime.fleet import Fleet, build_fleet
    from sitl.runtime.health_log import HealthLog

    if config.sim.state or getattr(args, "wipe", False):
        raise UserError("--state keeps one vehicle's MAVLink state (its system id is in the file); "
                        "it cannot be used with --count")
    from sitl.runtime.scenario import Scenario, load_scenario

    scenario = None if args.scenario is None else load_scenario(args.scenario)
    try:
        members = build_fleet(config, base_home=home, first_id=args.id, heading_rad=args.heading,
                              gain_table=gain_table)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    fleet_participants = []
    if config.recording.enabled:
        from sitl.runtime.fleet_recording import make_fleet_recorder

        fleet_participants.append(make_fleet_recorder(config.recording))
    participants = []
    try:
        for k, member in enumerate(members):
            vehicle_cfg = vehicle_config(args.transport, config, k)
            options = {}
            if args.transport == "dsp":  # one line per vehicle, naming its robot
                options["announce"] = functools.partial(_announce_robot, member.robot_id)
            with acting_for(member.robot_id):  # what opening its link logs names it
                transport = make_transport(args.transport, vehicle_cfg, **options)
            ps = [HealthLog()]
            if scenario is not None:  # each vehicle plays it, about its own home
                ps.append(Scenario(list(scenario.events), source=scenario.source))
            participants.append(ps if transport is None else [*ps, transport])
            if args.transport == "mavlink":
                log.info("robot %d (system id %d): %s", member.robot_id, member.robot_id,
                         " ".join(vehicle_cfg.mavlink.endpoints))
    except BaseException:
        for ps in participants:  # pseudo-terminals already opened are released
            for p in ps:
                try:
                    p.close(None)
                except Exception:  # closing a half-built transport must not hide why we stopped
                    log.exception("closing %s failed", p.name)
        raise
    fleet = Fleet(members, make_clock(config.period_s, config.sim.speedup), participants, fleet_participants,
                  near_miss_m=config.fleet.near_miss_m, collision_m=config.fleet.collision_m,
                  duration_s=config.sim.duration_s)
    fleet.monitor.observe(fleet.positions_m()[0])
    if fleet.monitor.current_min_m < config.fleet.collision_m:
        log.warning("two homes are %.2f m apart, closer than the collision distance (%g m): those vehicles "
                    "collide at the first step; use a larger --spacing", fleet.monitor.current_min_m,
                    config.fleet.collision_m)

    with stop_on_signals(fleet.stop):  # (at once if one came during the start-up)
        Console(fleet).start()
        where = (f"homes listed in [fleet] homes (first {home.lat_deg:.7f} {home.lon_deg:.7f} {home.alt_m:.1f} m)"
                 if config.fleet.homes else
                 f"homes {config.fleet.spacing_m:.0f} m apart from {home.lat_deg:.7f} {home.lon_deg:.7f}")
        log.info("HERO fleet of %d %s vehicles, robots %d..%d, %s, period %d ms, %s, "
                 "transport %s", len(members), config.sim.model, args.id, args.id + len(members) - 1,
                 where, config.dsp.period_ms,
                 "lockstep" if config.sim.speedup == 0 else f"speed-up {config.sim.speedup:g}", args.transport)
        report = fleet.run()
    log.info("stopped (%s): %s", fleet.stop_reason or "done", report.summary())
    for recorder in fleet_participants:
        if recorder.error is not None:
            print(f"sitl: the recording failed: {recorder.error}", file=sys.stderr)
            return 1
    return 0
