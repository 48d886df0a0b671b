"""``sitl``: run the simulated HERO helicopter behind a transport.

    sitl                                       # MAVLink to udp:127.0.0.1:14550 (QGroundControl)
    sitl --transport dsp --port pty            # creates a pseudo-terminal, prints its path
    sitl --transport dsp --port /dev/pts/2
    sitl --count 3 --transport mavlink udpin:127.0.0.1:14540   # three vehicles, on 14540..14542
    sitl --transport none --record flight.rrd  # nobody to talk to: fly alone

Without ``--transport`` the simulator speaks MAVLink to udp:127.0.0.1:14550,
where a ground station listens (as PX4's and ArduPilot's SITLs do).

The program's entry is :mod:`sitl.__main__` (``sitl``, ``python -m sitl``):
it keeps a stop signal that comes during these imports, so Ctrl+C and
SIGTERM stop the simulator cleanly at any moment, its start-up included
(``python -m sitl.runtime.cli`` runs the same program without that).

Exit status: 0 after a clean stop (duration reached, ``q``, Ctrl+C,
SIGTERM), 2 for a usage or configuration error (the message names the
problem), 1 if the simulator failed or a recording it was asked for failed.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: see README

import argparse
import logging
import sys

from model.airframes import AIRFRAMES
from model.estimator import EstimatorParams
from model.params import ControlParams
from model.units import Home
from protocol.mavlink.names import FLAVOUR_NAMES
from sitl.runtime.argtypes import finite
from sitl.runtime.config import DEFAULT_HOME, DEFAULT_MAVLINK_ENDPOINT, Config, ConfigError, load_config, to_toml
from sitl.runtime.participant import RobotTag, UserError
from sitl.runtime.stop_signals import stop_on_signals
from sitl.runtime.transports import TRANSPORTS, make_transport

__all__ = ["main", "build_parser", "config_from_args", "gain_table_from_args"]

log = logging.getLogger("sitl")

DEFAULT_TRANSPORT = "mavlink"
"""What ``sitl`` runs behind without ``--transport``: something a ground station finds by itself."""


def add_vehicle_args(parser: argparse.ArgumentParser) -> None:
    """The options every way of running the vehicle shares (sitl and sitl-tools fly)."""
    g = parser.add_argument_group("vehicle")
    g.add_argument("--config", metavar="FILE", help="TOML configuration (see --print-config)")
    g.add_argument("--model", choices=sorted(AIRFRAMES), help="airframe model (default marvin)")
    g.add_argument("--kappa", choices=ControlParams.KAPPA_METHODS,
                   help="how K(yaw) is computed (default exact)")
    g.add_argument("--period", type=int, metavar="MS", help="control period in ms (default 50)")
    g.add_argument("--seed", type=int, metavar="N", help="seed of every random draw (default 0)")
    g.add_argument("--estimator", choices=EstimatorParams.KINDS,
                   help="what the controller flies on: the Kalman filter on the sensors (default) or the truth")
    g.add_argument("--kappa-file", metavar="FILE.npz",
                   help="fly the gain table in FILE (sitl-tools gains); implies --kappa table. A table "
                        "for another period is refused, one for other model parameters flown with a warning")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sitl", description="Software-in-the-loop simulator of the HERO helicopter and its DSP.",
        epilog="Exit status: 0 after a clean stop, 2 for a usage or configuration error, 1 if the "
               "simulator or a recording failed.")
    parser.add_argument("--transport", choices=sorted(TRANSPORTS), default=DEFAULT_TRANSPORT,
                        help=f"what the ground side talks to: mavlink (the default: sends to "
                             f"{DEFAULT_MAVLINK_ENDPOINT}, where QGroundControl listens), dsp (PCComm serial; "
                             "with --port pty a pseudo-terminal), none (nothing: fly alone, e.g. to record)")
    parser.add_argument("endpoints", nargs="*", metavar="ENDPOINT",
                        help=f"mavlink endpoints: udp:HOST:PORT (default {DEFAULT_MAVLINK_ENDPOINT}), "
                             "udpin:, tcpin:, tcp:, or a serial device[:baud]")
    parser.add_argument("--id", type=int, default=1, metavar="N", help="robot (system) id, 1..255")
    parser.add_argument("--home", type=finite, nargs=3, metavar=("LAT", "LON", "ALT"),
                        help=f"home latitude, longitude (deg) and altitude (m); default {DEFAULT_HOME}")
    parser.add_argument("--heading", type=finite, default=0.0, metavar="RAD",
                        help="initial heading, rad from North, counter-clockwise")
    fleet = parser.add_argument_group("fleet")
    fleet.add_argument("--count", type=int, metavar="N",
                       help="fly N vehicles on one clock, robot ids --id, --id+1, ... (default 1)")
    fleet.add_argument("--spacing", type=finite, metavar="M",
                       help="their homes lie M metres apart on a line towards the East (default 10)")
    add_vehicle_args(parser)
    parser.add_argument("--speedup", type=finite, metavar="X",
                        help="pace relative to real time (default 1; 0 = lockstep, as fast as possible)")
    parser.add_argument("--duration", type=finite, metavar="S",
                        help="stop after S simulated seconds (default: run until stopped)")
    parser.add_argument("--scenario", metavar="FILE.toml",
                        help="a timeline of wind changes, failures, clears and ground commands at simulated "
                             "times ([[event]] time_s = S, do = \"fail gps off\"; see sitl.runtime.scenario)")
    dsp = parser.add_argument_group("dsp transport")
    dsp.add_argument("--port", metavar="PATH", help="serial device, or 'pty' to create a pseudo-terminal")
    dsp.add_argument("--baud", type=int, metavar="N", help="baud rate (default 115200)")
    mav = parser.add_argument_group("mavlink transport")
    mav.add_argument("--flavour", choices=FLAVOUR_NAMES,
                     help="autopilot semantics the heartbeat and modes follow (default px4)")
    mav.add_argument("--signing-key", metavar="FILE",
                     help="MAVLink 2 signing: a file with a passphrase or 64 hex digits; unsigned frames "
                          "then carry no authority, every frame sent is signed")
    mav.add_argument("--signing-trusted", action="append", metavar="ENDPOINT",
                     help="an endpoint over which SETUP_SIGNING may set the key (repeatable)")
    mav.add_argument("--gcs", action="append", metavar="ADDR[:PORT]",
                     help="a ground station with command authority (repeatable); others get telemetry only")
    mav.add_argument("--gcs-sysid", action="append", type=int, metavar="N",
                     help="a system id with command authority (repeatable)")
    mav.add_argument("--state", metavar="FILE",
                     help="keep the parameters set over MAVLink and the mission in FILE across restarts")
    mav.add_argument("--wipe", action="store_true", help="with --state: start clean (the file is removed)")
    rec = parser.add_argument_group("recording")
    rec.add_argument("--record", metavar="FILE.rrd", help="save a Rerun recording of the flight")
    rec.add_argument("--rerun", action="store_true", help="stream live to a Rerun viewer (spawned)")
    rec.add_argument("--rerun-connect", metavar="ADDR", help="stream live to a running Rerun viewer")
    parser.add_argument("--print-config", action="store_true",
                        help="print the effective configuration as TOML and exit")
    parser.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    return parser


def config_from_args(args: argparse.Namespace) -> Config:
    """The configuration file (if any) with the command-line overrides applied."""
    config = load_config(args.config)
    sim = {k: v for k, v in (("model", args.model), ("seed", args.seed),
                             ("speedup", getattr(args, "speedup", None)),
                             ("duration_s", getattr(args, "duration", None)),
                             ("state", getattr(args, "state", None))) if v is not None}
    if sim:
        config = config.override("sim", **sim)
    if args.period is not None:
        config = config.override("dsp", period_ms=args.period)
    if args.kappa is not None:
        config = config.override("control", kappa=args.kappa)
    if getattr(args, "estimator", None) is not None:
        config = config.override("estimator", kind=args.estimator)
    if getattr(args, "kappa_file", None) is not None:
        if args.kappa not in (None, "table"):
            raise UserError(f"--kappa-file flies a table; it cannot be combined with --kappa {args.kappa}")
        config = config.override("control", kappa="table")
    serial = {k: v for k, v in (("port", getattr(args, "port", None)),
                                ("baud", getattr(args, "baud", None))) if v is not None}
    if serial:
        config = config.override("serial", **serial)
    mavlink = {k: v for k, v in (("endpoints", tuple(getattr(args, "endpoints", None) or ()) or None),
                                 ("flavour", getattr(args, "flavour", None)),
                                 ("signing_key", getattr(args, "signing_key", None)),
                                 ("signing_trusted", _tuple(getattr(args, "signing_trusted", None))),
                                 ("gcs", _tuple(getattr(args, "gcs", None))),
                                 ("gcs_sysids", _tuple(getattr(args, "gcs_sysid", None)))) if v is not None}
    if mavlink:
        config = config.override("mavlink", **mavlink)
    recording = {k: v for k, v in (("path", getattr(args, "record", None)),
                                   ("spawn", getattr(args, "rerun", None) or None),
                                   ("connect", getattr(args, "rerun_connect", None))) if v is not None}
    if recording:
        config = config.override("recording", **recording)
    fleet = {k: v for k, v in (("count", getattr(args, "count", None)),
                               ("spacing_m", getattr(args, "spacing", None))) if v is not None}
    if fleet:
        config = config.override("fleet", **fleet)
    return config


def _tuple(values):
    return tuple(values) if values else None


def gain_table_from_args(args: argparse.Namespace, config: Config):
    """The GainTable of ``--kappa-file`` (None without it), checked against ``config``.

    A missing or corrupt file, or one designed for another control law or period, is a
    UserError. A table designed for other model parameters is flown with a
    warning (deliberate, e.g. to test the nominal controller on an identified
    vehicle); other LQR weights than [control] q/r are noted at info level.
    """
    path = getattr(args, "kappa_file", None)
    if path is None:
        return None
    from model.kappa_file import KappaFileError, compare_design, load_kappa_file

    try:
        kf = load_kappa_file(path)
    except KappaFileError as exc:
        raise UserError(f"--kappa-file: {exc}") from None
    from model.kappa import weights

    diff = compare_design(kf, config.model, config.period_s, *weights(config.control))
    if diff["law"]:
        raise UserError(f"--kappa-file {path}: {diff['law'][0]} ([control] law); fly it with that law, or make "
                        f"a table for this one with sitl-tools gains")
    if diff["period"]:
        raise UserError(f"--kappa-file {path}: {diff['period'][0]}; regenerate it with "
                        f"sitl-tools gains --period {config.dsp.period_ms}")
    if config.sim.model != "marvin":
        log.warning("--kappa-file %s is ignored by the %s model", path, config.sim.model)
    if diff["params"]:
        log.warning("--kappa-file %s was designed for other model parameters (%s): flying its gains "
                    "on this vehicle anyway", path, "; ".join(diff["params"]))
    if diff["weights"]:
        log.info("--kappa-file %s: its LQR weights differ from [control] q/r/rate; the table's gains are flown", path)
    return kf.table


def home_from_args(args: argparse.Namespace, config: Config) -> Home:
    """``--home`` (or the default); the first of ``[fleet] homes`` when they are listed (then
    ``--home`` and ``--spacing``, which would place them, are refused)."""
    if config.fleet.homes:
        for flag, given in (("--home", args.home), ("--spacing", getattr(args, "spacing", None))):
            if given is not None:
                raise UserError(f"{flag}: the homes are listed in [fleet] homes; drop {flag} or the list")
        return _home(config.fleet.homes[:3], "[fleet] homes")
    return _home(args.home if args.home is not None else DEFAULT_HOME, "--home")


def _home(triple, where: str) -> Home:
    lat, lon, alt = triple
    try:
        return Home(lat, lon, alt)
    except ValueError as exc:
        raise UserError(f"{where}: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = logging.StreamHandler(sys.stderr)
    handler.addFilter(RobotTag())  # a fleet's lines name the robot they are about
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s: %(robot)s%(message)s"))
    logging.basicConfig(level=args.log_level.upper(), handlers=[handler])
    try:
        config = config_from_args(args)
        if args.print_config:
            sys.stdout.write(to_toml(config))
            return 0
        if not 1 <= args.id <= 255:
            raise UserError(f"--id {args.id}: a robot id is 1..255")
        if args.id + config.fleet.count - 1 > 255:
            raise UserError(f"--id {args.id} with --count {config.fleet.count}: robot ids would reach "
                            f"{args.id + config.fleet.count - 1}; a robot id is 1..255")
        if args.endpoints and args.transport != "mavlink":
            raise UserError(f"endpoints {args.endpoints} are only for --transport mavlink")
        if args.flavour is not None and args.transport != "mavlink":
            raise UserError(f"--flavour {args.flavour} is only for --transport mavlink "
                            f"(this run uses --transport {args.transport})")
        for name in ("port", "baud"):
            if getattr(args, name) is not None and args.transport != "dsp":
                raise UserError(f"--{name} is only for --transport dsp (this run uses --transport {args.transport})")
        home = home_from_args(args, config)
        return _run(args, config, home)
    except (ConfigError, UserError) as exc:
        print(f"sitl: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path of the user's that cannot be read or written
        if exc.filename is None:
            raise
        print(f"sitl: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output went away (``| head``)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _run(args: argparse.Namespace, config: Config, home: Home) -> int:
    if config.fleet.count > 1:
        from sitl.runtime.fleet_cli import run_fleet

        return run_fleet(args, config, home, gain_table_from_args(args, config))
    from sitl.runtime.clock import make_clock
    from sitl.runtime.console import Console
    from sitl.runtime.simulation import Simulation, build_vehicle

    vehicle = build_vehicle(config, home=home, heading_rad=args.heading, robot_id=args.id,
                            gain_table=gain_table_from_args(args, config))
    participants = []
    recorder = None
    if config.recording.enabled:
        from sitl.runtime.recording import make_recorder

        recorder = make_recorder(config.recording)
        participants.append(recorder)
    from sitl.runtime.health_log import HealthLog

    participants.append(HealthLog())
    if args.scenario is not None:
        from sitl.runtime.scenario import load_scenario

        participants.append(load_scenario(args.scenario))
    if config.sim.state and args.transport != "mavlink":
        raise UserError(f"--state {config.sim.state}: only the MAVLink transport keeps state")
    if getattr(args, "wipe", False) and not config.sim.state:
        raise UserError("--wipe starts a --state file clean: give --state FILE too")
    transport = make_transport(args.transport, config)
    if config.sim.state:
        from protocol.mavlink.state_store import StateFile

        transport.persist_to(StateFile(config.sim.state), wipe=args.wipe)
    if transport is not None:
        participants.append(transport)
    clock = make_clock(config.period_s, config.sim.speedup)
    sim = Simulation(vehicle, clock, participants, duration_s=config.sim.duration_s)

    with stop_on_signals(sim.stop):  # (at once if one came during the start-up)
        Console(sim).start()
        log.info("HERO %s model, robot %d, home %.7f %.7f %.1f m, period %d ms, %s, transport %s",
                 config.sim.model, args.id, home.lat_deg, home.lon_deg, home.alt_m, config.dsp.period_ms,
                 "lockstep" if config.sim.speedup == 0 else f"speed-up {config.sim.speedup:g}", args.transport)
        report = sim.run()
    log.info("stopped (%s): %s", sim.stop_reason or "done", report.summary())
    if recorder is not None and recorder.error is not None:
        print(f"sitl: the recording failed: {recorder.error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    # python -m sitl.runtime.cli: the same program as sitl, except that a stop signal during the
    # imports above is not kept (python -m sitl keeps it)
    sys.exit(main())
