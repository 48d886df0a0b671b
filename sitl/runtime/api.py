"""Start and stop a simulated HERO from Python: what a ground-software test suite uses.

    from sitl.runtime.api import Simulator

    with Simulator(transport=("mavlink", "dsp"), speedup=10) as sim:
        link = sim.link                       # where to reach vehicle 1
        mavutil.mavlink_connection(link.mavlink_url)   # "udpout:127.0.0.1:PORT"
        serial.Serial(link.dsp_port)                   # "/dev/pts/N"
        sim.call(lambda v: v.flying)          # read the vehicle in the simulation thread

The simulator runs in a background thread of this process (the same loop as
``sitl``), behind any transport -- ``mavlink`` (it listens on a free UDP port of
127.0.0.1 unless ``endpoints`` say otherwise), ``dsp`` (a fresh
pseudo-terminal), several at once, or ``none`` -- in lockstep (``speedup=0``,
as fast as possible) or paced (``speedup`` times real time). Ports are chosen
by the operating system and reported on :attr:`Simulator.links` once
:meth:`Simulator.start` returns: nothing is guessed, so parallel test runs do not
collide. :meth:`Simulator.stop` stops the loop, closes every port and finishes
the recording; it is idempotent and also runs on leaving a ``with`` block.

``vehicles`` is the fleet size: N vehicles on one clock (the fleet ``sitl
--count N`` runs: homes ``spacing_m`` apart, robot ids 1..N, seeds seed..seed+N-1,
separation watched), each behind its own transports, one :class:`VehicleLink`
per vehicle in :attr:`Simulator.links`; the recording holds the whole fleet.
Logging is the caller's (loggers ``sitl.*``): a handler given
:class:`~sitl.runtime.participant.RobotTag`, with ``%(robot)s`` in its format,
names the vehicle each line of a fleet is about.

Mistakes in the arguments (an unknown transport, a bad path or endpoint) are
:class:`~sitl.runtime.participant.UserError` raised by the constructor or
:meth:`Simulator.start`; a simulator that fails while running re-raises its
error from :meth:`Simulator.stop`.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl.runtime.config import DEFAULT_HOME, Config, ConfigError, load_config
from sitl.runtime.participant import BackgroundThread, Participant, Role, UserError

__all__ = ["Simulator", "VehicleLink", "TRANSPORT_NAMES", "LOOPBACK_MAVLINK"]

TRANSPORT_NAMES = ("mavlink", "dsp", "none")
LOOPBACK_MAVLINK = "udpin:127.0.0.1:0"
"""The API's MAVLink endpoint by default: listen on a free UDP port of 127.0.0.1 (reported)."""


@dataclass(frozen=True)
class VehicleLink:
    """Where one simulated vehicle is reached.

    ``dsp_port``: the DSP link's pseudo-terminal or device (None without the dsp
    transport). ``mavlink``: (host, port) of each MAVLink endpoint the vehicle
    listens or serves on, in the order given. ``mavlink_url``: a pymavlink
    connection string for the first of them (``udpout:HOST:PORT`` for a UDP
    listener, ``tcp:HOST:PORT`` for a TCP server), None without one.
    """

    robot_id: int
    dsp_port: str | None
    mavlink: tuple[tuple[str, int], ...]
    mavlink_url: str | None

    @property
    def mavlink_port(self) -> int | None:
        return self.mavlink[0][1] if self.mavlink else None


class _Ready(Participant):
    """Started after every other participant: tells :meth:`Simulator.start` that all ports are open."""

    name = "api readiness"
    role = Role.TRANSPORT

    def __init__(self) -> None:
        self.started = threading.Event()

    def start(self, sim) -> None:
        self.started.set()


class Simulator:
    """One simulated HERO, or a fleet of them, in a background thread.

    Parameters
    ----------
    transport:
        ``"mavlink"``, ``"dsp"``, ``"none"``, or several, e.g. ``("mavlink", "dsp")``.
    speedup:
        1 = real time (default), 10 = ten times faster, 0 = lockstep (as fast as possible).
    vehicles:
        How many vehicles (robot ids 1..N): more than one is a fleet.
    spacing_m:
        A fleet's homes this far apart (default the configuration's ``[fleet] spacing_m``).
    config:
        A :class:`~sitl.runtime.config.Config`, a path to a TOML file, or None for the defaults.
    seed:
        Overrides ``[sim] seed`` (every random draw); None keeps the configuration's.
    endpoints:
        MAVLink endpoints (``udpin:``, ``tcpin:``, ``udp:``, ...); default one free UDP port.
    flavour:
        MAVLink autopilot flavour (``px4``, ``ardupilot``, ``generic``); default the configuration's.
    dsp_port:
        ``"pty"`` (default: a fresh pseudo-terminal) or a serial device.
    record:
        Path of an .rrd recording of the run (None: none).
    home:
        (lat deg, lon deg, alt m) of home; default the project's.
    duration_s:
        Stop by itself after this much simulated time (0: only :meth:`stop`).
    participants:
        Extra participants (scenarios, observers) for the loop (of vehicle 1 in a fleet).
    """

    def __init__(self, *, transport: str | Sequence[str] = "mavlink", speedup: float = 1.0, vehicles: int = 1,
                 config: Config | str | os.PathLike | None = None, seed: int | None = None,
                 endpoints: Sequence[str] | None = None, flavour: str | None = None, dsp_port: str = "pty",
                 record: str | os.PathLike | None = None, home: tuple[float, float, float] | None = None,
                 duration_s: float = 0.0, participants: Iterable[Participant] = (),
                 spacing_m: float | None = None) -> None:
        names = (transport,) if isinstance(transport, str) else tuple(transport)
        unknown = [n for n in names if n not in TRANSPORT_NAMES]
        if unknown or not names:
            raise UserError(f"transport {transport!r}: choose from {', '.join(TRANSPORT_NAMES)} (or several)")
        self.transports = tuple(n for n in names if n != "none")
        if not (isinstance(vehicles, int) and vehicles >= 1):
            raise UserError(f"vehicles {vehicles!r}: a fleet has 1 or more vehicles")
        if not (isinstance(speedup, (int, float)) and speedup >= 0):
            raise UserError(f"speedup {speedup!r}: must be >= 0 (0 = lockstep)")
        base = config if isinstance(config, Config) else self._load(config)
        overrides: dict[str, Any] = {"speedup": float(speedup), "duration_s": float(duration_s)}
        if seed is not None:
            overrides["seed"] = int(seed)
        try:
            cfg = base.override("sim", **overrides)
            if "mavlink" in self.transports:
                cfg = cfg.override("mavlink", endpoints=tuple(endpoints or (LOOPBACK_MAVLINK,)),
                                   **({"flavour": flavour} if flavour else {}))
            if "dsp" in self.transports:
                cfg = cfg.override("serial", port=dsp_port)
            if record is not None:
                cfg = cfg.override("recording", path=os.fspath(record))
            if vehicles > 1:
                cfg = cfg.override("fleet", count=vehicles,
                                   **({"spacing_m": float(spacing_m)} if spacing_m is not None else {}))
        except (ConfigError, ValueError) as exc:
            raise UserError(str(exc)) from None
        self.config = cfg
        self.vehicle_count = vehicles
        self.home = home or DEFAULT_HOME
        self.record = Path(record) if record is not None else None
        self._extra = list(participants)
        self._thread: threading.Thread | None = None
        self._sim = None
        self._parts: list[Participant] = []
        self._by_name: list[dict[str, Participant]] = []
        self._error: BaseException | None = None
        self.report = None
        """The run's :class:`~sitl.runtime.simulation.RunReport`, once stopped."""
        self.recorder = None

    @staticmethod
    def _load(path) -> Config:
        try:
            return load_config(os.fspath(path) if path is not None else None)
        except ConfigError as exc:
            raise UserError(str(exc)) from None

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self, timeout: float = 30.0) -> "Simulator":
        """Build the vehicle and its transports, start the loop; returns once every port is open."""
        if self._thread is not None:
            raise RuntimeError("this Simulator was started already (make a new one)")
        from model.units import Home

        try:
            home = Home(*self.home)
        except (TypeError, ValueError) as exc:
            raise UserError(f"home {self.home!r}: {exc}") from None
        ready = _Ready()
        if self.vehicle_count == 1:
            sim = self._build_one(home, ready)
        else:
            sim = self._build_fleet(home, ready)
        self._sim = sim

        def run() -> None:
            try:
                self.report = sim.run()
            except BaseException as exc:  # surfaced by start() or stop()
                self._error = exc
            finally:
                ready.started.set()

        self._thread = BackgroundThread(run, "hero-sitl")
        self._thread.start()
        if not ready.started.wait(timeout):
            self.stop()
            raise RuntimeError(f"the simulator did not start within {timeout:g} s")
        if self._error is not None:
            error, self._error = self._error, None
            self._thread.join(timeout)
            raise error
        return self

    def _transport(self, name: str, config: Config) -> Participant:
        from sitl.runtime.transports import make_transport

        if name == "dsp":  # the pseudo-terminal's path is reported on links, not printed
            from protocol.dsp.transport import DspTransport

            transport = DspTransport(config.serial.port, baud=config.serial.baud, announce=None)
            transport.open()
            return transport
        return make_transport(name, config)

    def _build_one(self, home, ready: _Ready):
        from sitl.runtime.clock import make_clock
        from sitl.runtime.simulation import Simulation, build_vehicle

        vehicle = build_vehicle(self.config, home=home, robot_id=1)
        parts: list[Participant] = []
        if self.config.recording.enabled:
            from sitl.runtime.recording import make_recorder

            self.recorder = make_recorder(self.config.recording)
            parts.append(self.recorder)
        by_name = {name: self._transport(name, self.config) for name in self.transports}
        self._by_name = [by_name]
        parts += [*by_name.values(), *self._extra, ready]
        self._parts = parts
        return Simulation(vehicle, make_clock(self.config.period_s, self.config.sim.speedup), parts,
                          duration_s=self.config.sim.duration_s)

    def _build_fleet(self, home, ready: _Ready):
        from sitl.runtime.clock import make_clock
        from sitl.runtime.fleet import Fleet, build_fleet
        from sitl.runtime.fleet_cli import vehicle_config

        cfg = self.config
        try:
            members = build_fleet(cfg, base_home=home)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        fleet_parts = []
        if cfg.recording.enabled:
            from sitl.runtime.fleet_recording import make_fleet_recorder

            self.recorder = make_fleet_recorder(cfg.recording)
            fleet_parts.append(self.recorder)
        per_vehicle: list[list[Participant]] = []
        self._by_name = []
        for k in range(len(members)):
            by_name = {}
            for name in self.transports:
                by_name[name] = self._transport(name, vehicle_config(name, cfg, k))
            self._by_name.append(by_name)
            per_vehicle.append(list(by_name.values()) + (list(self._extra) if k == 0 else []))
        per_vehicle[-1].append(ready)  # the fleet starts its vehicles' participants in order: this one last
        self._parts = [p for ps in per_vehicle for p in ps]
        return Fleet(members, make_clock(cfg.period_s, cfg.sim.speedup), per_vehicle, fleet_parts,
                     near_miss_m=cfg.fleet.near_miss_m, collision_m=cfg.fleet.collision_m,
                     duration_s=cfg.sim.duration_s)

    def stop(self, timeout: float = 30.0):
        """Stop the loop, close every port, finish the recording; the run's report (idempotent).

        Re-raises an error the simulator failed with while running.
        """
        if self._thread is None:
            return self.report
        self._sim.stop("stopped by the API")
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise RuntimeError(f"the simulator did not stop within {timeout:g} s")
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        if self.recorder is not None and self.recorder.error is not None:
            raise RuntimeError(f"the recording failed: {self.recorder.error}")
        return self.report

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> "Simulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- where to reach it -----------------------------------------------------------------------
    @property
    def links(self) -> list[VehicleLink]:
        """One :class:`VehicleLink` per vehicle, robot ids 1..N (after :meth:`start`)."""
        if self._sim is None:
            raise RuntimeError("start() the simulator first")
        return [self._link(k + 1, by_name) for k, by_name in enumerate(self._by_name)]

    @staticmethod
    def _link(robot_id: int, by_name: dict) -> VehicleLink:
        dsp = by_name["dsp"].path if "dsp" in by_name else None
        mav = by_name.get("mavlink")
        addresses: tuple[tuple[str, int], ...] = ()
        url = None
        if mav is not None:
            addresses = tuple(tuple(b) for b in mav.bound if b is not None)
            kinds = [ep.spec.kind for ep in mav.endpoints]
            listening = [(k, b) for k, b in zip(kinds, mav.bound) if b is not None and k in ("udpin", "tcpin")]
            if listening:
                kind, (host, port) = listening[0]
                url = f"{'udpout' if kind == 'udpin' else 'tcp'}:{host}:{port}"
        return VehicleLink(robot_id, dsp, addresses, url)

    @property
    def link(self) -> VehicleLink:
        """The first (or only) vehicle's :class:`VehicleLink`."""
        return self.links[0]

    def call(self, fn: Callable[[Any], Any], timeout: float = 10.0, robot_id: int = 1) -> Any:
        """``fn(vehicle)`` run in the simulation thread (between two steps) on vehicle ``robot_id``;
        its result or its exception."""
        if not self.running:
            raise RuntimeError("the simulator is not running")
        done = threading.Event()
        box: dict[str, Any] = {}

        def run(vehicle) -> None:
            try:
                box["value"] = fn(vehicle)
            except BaseException as exc:
                box["error"] = exc
            finally:
                done.set()

        if not 1 <= robot_id <= self.vehicle_count:
            raise ValueError(f"robot_id {robot_id}: this simulator has vehicles 1..{self.vehicle_count}")
        if self.vehicle_count == 1:
            self._sim.call_soon(run)
        else:
            self._sim.call_on(robot_id - 1, run)
        if not done.wait(timeout):
            raise TimeoutError(f"the simulation thread did not run the call within {timeout:g} s")
        if "error" in box:
            raise box["error"]
        return box["value"]
