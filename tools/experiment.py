"""``sitl-tools experiment NAME``: the identification experiments of section 4.4.2, flown and logged.

The source proposes eight experiments, all "starting from hover" and "flown
by a pilot on the ground" so the logs describe the helicopter, not the
helicopter with its controller:

==================  =========================================================  ===============
name                manoeuvre                                                  identifies
==================  =========================================================  ===============
hover               hold a hover as still as possible                          E6, E7, E8
throttle-rotor      throttle steps, the rest held near hover                   k1
collective-rotor    collective steps, throttle held                            k2 (E1 known)
vertical            smooth climbs and descents (+-3 m), flown on the loops      E3/E2
cyclic              doublets on the cyclic x, then on the cyclic y             E4x/E5x, E4y/E5y
tail-turn           turns on the tail rotor alone, collective held             E9
collective-turn     turns on the collective, tail rotor held                   k3
lateral             heading swung side to side on the tail, cyclic held        k4 (and E10)
==================  =========================================================  ===============

The simulated pilot flies :class:`~model.helicopter.HelicopterModel` directly
in lockstep. It knows the *design* model (``--config``), not the vehicle
(``--params``): it first finds the vehicle's trim -- an LQR with integral
action on x, y, z, yaw and roll, designed on the design model, hovering for
``--warmup`` seconds (not logged) until the helicopter sits still and level,
which is where the source's "perfect hover" is. Then the manoeuvre is
logged: each input is either excited (trim plus the manoeuvre's steps,
doublets or sweeps -- open loop), held at the trim, or left to the pilot's
stabilising loop (the same LQR's row for that input, integrators frozen),
so the excited axis stays open loop while the pilot keeps the others near
hover. Commands are integers, as the DSP's: the pilot rounds with error
feedback, so a trim between two integers is held on average. The pilot sees
the helicopter itself; the log gets the sensors' noise (``--noise``, seeded
by ``--seed``). Output: the CSV of the recording contract (``--out``), and
with ``--rrd`` the same as a Rerun recording (``sitl-tools import-log``'s
layout).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.params import INPUT_NAMES, OUTPUT_NAMES
from tools._common import positive
from tools.flightlog import FlightLog, from_model_units

__all__ = ["add_arguments", "run", "EXPERIMENTS", "Experiment", "fly_experiment", "fly_all",
           "parse_noise", "NOISE_PRESETS", "PilotDesign"]

SPC, SPX, SPY, SPH, STH = range(5)
_INTEGRATED = (0, 1, 2, 8, 6)  # x, y, z, Bz, Bx: still, at its heading, and level
_INTEGRAL_WEIGHT = 0.2  # integrator weights relative to the states' (trim found in ~30 s)

NOISE_PRESETS = {
    "none": {},
    "typical": {"x": 0.05, "y": 0.05, "z": 0.05, "vx": 0.02, "vy": 0.02, "vz": 0.02,
                "Bx": 0.002, "By": 0.002, "Bz": 0.002, "Wx": 0.005, "Wy": 0.005, "Wz": 0.005, "Wr": 2.0},
}
"""Standard deviations of the sensor noise per output (m, m/s, rad, rad/s, rpm). ``typical``:
a GNSS/INS-class navigation solution (5 cm, 2 cm/s, 0.1 deg, 0.3 deg/s) and a 2 rpm tachometer."""

_GROUPS = {"position": ("x", "y", "z"), "velocity": ("vx", "vy", "vz"), "attitude": ("Bx", "By", "Bz"),
           "rate": ("Wx", "Wy", "Wz"), "rotor": ("Wr",)}


def parse_noise(text: str) -> dict[str, float]:
    """``typical``, ``none``, or ``NAME=STD,...`` with NAME an output (x, vx, Bz, Wr, ...) or a group
    (position, velocity, attitude, rate, rotor); later items override earlier ones."""
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        if item in NOISE_PRESETS:
            out.update(NOISE_PRESETS[item])
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise ValueError(f"{item!r}: expected NAME=STD or one of {', '.join(NOISE_PRESETS)}")
        try:
            std = float(value)
        except ValueError:
            raise ValueError(f"{item!r}: {value!r} is not a number") from None
        if not (math.isfinite(std) and std >= 0):
            raise ValueError(f"{item!r}: a standard deviation must be finite and >= 0")
        names = _GROUPS.get(name, (name,) if name in OUTPUT_NAMES else None)
        if names is None:
            raise ValueError(f"{item!r}: {name!r} is not an output ({' '.join(OUTPUT_NAMES)}) "
                             f"or a group ({', '.join(_GROUPS)})")
        out.update({n: std for n in names})
    return out


# -- excitation signals (t in s from the start of the log) ------------------------------------------

def _multistep(t: float, levels, dwell_s: float) -> float:
    """A repeated staircase of ``levels``, ``dwell_s`` each."""
    return levels[int(t // dwell_s) % len(levels)]


def _doublet2(t: float, period_s: float, pulse_s: float) -> float:
    """+1, -1, -1, +1 pulses of ``pulse_s`` at the start of every ``period_s``: the rate returns
    to zero and so does the angle it integrates."""
    k = int((t % period_s) // pulse_s)
    return (1.0, -1.0, -1.0, 1.0)[k] if k < 4 else 0.0


@dataclass(frozen=True)
class Experiment:
    """One experiment: what each input does (``roles``: excite / hold / loop / trim), the
    open-loop excitation ``signal(t, amplitude) -> {input index: offset}``, the moving
    ``reference(t, amplitude) -> {state index: offset}`` the loops follow (a pilot climbing
    or turning) and the states the loops regulate."""

    name: str
    number: int
    title: str
    identifies: str
    roles: tuple[str, str, str, str, str]
    amplitude: float
    signal: object = None
    reference: object = None  # reference(t, amplitude) -> {state index: offset}: a pilot's manoeuvre
    regulates: tuple[int, ...] = tuple(range(11))  # the states the pilot's loops hold

    def offsets(self, t: float, amplitude: float) -> dict[int, float]:
        return self.signal(t, amplitude) if self.signal is not None else {}


def _throttle(t, a):
    return {STH: a * _multistep(t, (1, -1, 1, 0, -1, 1, -1, 0), 3.0)}


def _collective_steps(t, a):
    return {SPC: a * _multistep(t, (1, 0, -1, 0, -1, 1, 0, 1, -1, 0), 2.0)}


def _climbs(t, a):  # smooth climbs and descents, z in mm
    return {2: a * math.sin(2 * math.pi * t / 15.0) * math.sin(2 * math.pi * t / 47.0)}


def _cyclic(t, a):  # cyclic x for 10 s, then cyclic y for 10 s, ...
    which = SPX if (t // 10.0) % 2 == 0 else SPY
    return {which: a * _doublet2(t, 2.0, 0.5)}


def _tail(t, a):
    return {SPH: a * _doublet2(t, 4.0, 0.5)}


def _collective_heading(t, a):  # yaw in steps
    return {8: a * math.sin(2 * math.pi * t / 10.0)}


def _lateral_heading(t, a):  # yaw in steps
    return {8: a * math.sin(2 * math.pi * t / 12.0)}


_ALL = tuple(range(11))
_NO_HEIGHT = (0, 1, 3, 4, 6, 7, 8, 9, 10)        # z, vz free: only throttle/collective reach them
_NO_YAW = (0, 1, 2, 3, 4, 5, 6, 7, 10)           # Bz, Wz free: only collective/tail reach them
_VERTICAL_YAW_ROTOR = (2, 5, 8, 9, 10)           # z, vz, Bz, Wz, Wr: no horizontal loop

EXPERIMENTS = {e.name: e for e in (
    Experiment("hover", 1, "hover", "E6, E7, E8 (and the hover throttle)",
               ("trim",) * 5, 0.0),
    Experiment("throttle-rotor", 2, "throttle - rotor", "k1",
               ("loop", "loop", "loop", "loop", "excite"), 40.0, _throttle),
    Experiment("collective-rotor", 3, "collective - rotor", "k2 (with E1)",
               ("excite", "loop", "loop", "loop", "hold"), 30.0, _collective_steps,
               regulates=(0, 1, 3, 4, 6, 7, 8, 9)),
    Experiment("vertical", 4, "vertical motion", "E3/E2",
               ("loop",) * 5, 3000.0, None, _climbs),
    Experiment("cyclic", 5, "cyclic", "E4x/E5x, E4y/E5y",
               ("loop", "excite", "excite", "loop", "loop"), 25.0, _cyclic, regulates=_VERTICAL_YAW_ROTOR),
    Experiment("tail-turn", 6, "turn on the tail rotor", "E9",
               ("hold", "loop", "loop", "excite", "loop"), 6.0, _tail, regulates=_NO_YAW),
    Experiment("collective-turn", 7, "turn on the collective", "k3",
               ("loop", "loop", "loop", "hold", "loop"), 340.0, None, _collective_heading,
               regulates=_NO_HEIGHT),
    Experiment("lateral", 8, "lateral motion", "k4 (and E10)",
               ("loop", "hold", "hold", "loop", "loop"), 1024.0, None, _lateral_heading,
               regulates=_VERTICAL_YAW_ROTOR),
)}
"""The eight experiments of section 4.4.2, by name, in the source's order."""


class PilotDesign:
    """The pilot's LQR designs, on the design model at yaw 0 (errors in the heading frame).

    :meth:`integral` -- all five inputs, plus the running sums of the x, y, z,
    yaw and roll errors: integrating roll makes the trim it finds the level
    one (sph at the tail's neutral point, so spc where the collective makes no
    torque, so the rotor at its hover speed). :meth:`loop` -- only some
    inputs, regulating only the states they can reach (A[S, S], B[S, L]).
    """

    def __init__(self, params, period_s: float, control) -> None:
        from dataclasses import replace

        from model.kappa import weights
        from model.linear import linearize

        lin = linearize(params, period_s, 0.0)
        self.A, self.B = lin.A, lin.B
        # the pilot's own loops: on the 11 states (a pilot does not model the servo lag)
        self.Q, self.R, _ = weights(replace(control, law="seed"))  # the seed law: no cross weight
        self.trim = np.array(params.hover_inputs, float)
        self.bounds = np.array(params.input_bounds, float)

    def integral(self):
        """(K_state 5x11, K_int 5x5, C 5x11): u = trim - K_state e - K_int sum(C e)."""
        from scipy.linalg import solve_discrete_are

        n, m, k = 11, 5, len(_INTEGRATED)
        C = np.zeros((k, n))
        for r, c in enumerate(_INTEGRATED):
            C[r, c] = 1.0
        A = np.block([[self.A, np.zeros((n, k))], [C, np.eye(k)]])
        B = np.vstack([self.B, np.zeros((k, m))])
        q = np.diag(self.Q)
        Qa = np.diag(np.concatenate([q, _INTEGRAL_WEIGHT * q[list(_INTEGRATED)]]))
        P = solve_discrete_are(A, B, Qa, self.R)
        K = np.linalg.solve(self.R + B.T @ P @ B, B.T @ P @ A)
        return K[:, :n], K[:, n:], C

    def loop(self, inputs, states) -> np.ndarray:
        """K (5x11) using only ``inputs`` (indices) to regulate only ``states`` (indices); zeros elsewhere."""
        from model.lqr import lqr_gain

        K = np.zeros((5, 11))
        if not inputs or not states:
            return K
        S, L = np.array(states), np.array(inputs)
        K[np.ix_(L, S)] = lqr_gain(self.A[np.ix_(S, S)], self.B[np.ix_(S, L)],
                                   self.Q[np.ix_(S, S)], self.R[np.ix_(L, L)])
        return K


class _Quantiser:
    """Integer commands whose average is the wanted value (rounding with error feedback)."""

    def __init__(self) -> None:
        self.err = np.zeros(5)

    def __call__(self, v: np.ndarray, bounds: np.ndarray) -> np.ndarray:
        want = v + self.err
        q = np.clip(np.floor(want + 0.5), bounds[:, 0], bounds[:, 1])
        self.err = np.clip(want - q, -1.0, 1.0)
        return q


def _heading_error(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    from model.kappa import rotation

    d = x - ref
    d[8] = math.remainder(d[8], 4096)
    return rotation(x[8]) @ d


def fly_experiment(name: str, vehicle, design_params, period_s: float, control, *,
                   duration_s: float = 60.0, warmup_s: float = 60.0, altitude_m: float = 20.0,
                   heading_steps: float = 0.0, amplitude: float = 1.0, noise: dict | None = None,
                   seed: int = 0) -> FlightLog:
    """Fly experiment ``name`` on the ``vehicle`` parameters; the pilot knows ``design_params``.

    ``amplitude`` scales the experiment's excitation. Returns the log in
    physical units with the sensor ``noise`` (std per output) added.
    """
    from model.helicopter import HelicopterModel
    from sitl.runtime.participant import UserError

    exp = EXPERIMENTS[name]
    design = PilotDesign(design_params, period_s, control)
    K_state, K_int, C_int = design.integral()
    roles = exp.roles
    K_loop = design.loop([i for i, r in enumerate(roles) if r == "loop"], exp.regulates)
    heli = HelicopterModel(vehicle, period_s, z=altitude_m * 1e3, yaw_steps=heading_steps,
                           rotor_rpm=design_params.E6, inputs=tuple(design.trim))
    ref = np.array(heli.state(), float)
    ref[3:8] = 0.0
    ref[9] = 0.0
    ref[10] = design_params.E6
    quant = _Quantiser()
    integ = np.zeros(len(_INTEGRATED))
    bounds = design.bounds

    def trim_step():
        nonlocal integ
        d = _heading_error(np.array(heli.state()), ref)
        u = quant(design.trim - K_state @ d - K_int @ integ, bounds)
        heli.step(tuple(u))
        integ = integ + C_int @ _heading_error(np.array(heli.state()), ref)
        return u

    warm = max(0, round(warmup_s / period_s))
    tail = max(1, round(min(10.0, warmup_s / 4) / period_s)) if warm else 1
    recent = []
    for k in range(warm):
        u = trim_step()
        if k >= warm - tail:
            recent.append(u)
    u_trim = np.mean(recent, axis=0) if recent else design.trim.copy()
    pinned = [INPUT_NAMES[i] for i in range(5)
              if warm and (u_trim[i] <= bounds[i, 0] + 0.5 or u_trim[i] >= bounds[i, 1] - 0.5)
              and i not in (SPX, SPY)]
    if pinned:
        raise UserError(f"experiment {name}: the vehicle cannot hover inside its input ranges: the trim "
                        f"of {', '.join(pinned)} sits at its limit (check --params: e.g. sth^h = "
                        f"k2/k1 (E6/E1)^2 E7 = {vehicle.hover_inputs[4]:.0f}, range "
                        f"{vehicle.sth_min}..{vehicle.sth_max})")
    x_trim = np.array(heli.state(), float)
    x_trim[3:8] = 0.0
    x_trim[9] = 0.0
    n = max(2, round(duration_s / period_s) + 1)
    rows_u = np.empty((n, 5))
    rows_y = np.empty((n, 13))
    rows_u[0] = recent[-1] if recent else design.trim
    rows_y[0] = heli.outputs()
    for k in range(1, n):
        t = (k - 1) * period_s
        if roles[0] == "trim":
            u = trim_step()
        else:
            target = x_trim.copy()
            if exp.reference is not None:
                for j, off in exp.reference(t, exp.amplitude * amplitude).items():
                    target[j] += off
            d = _heading_error(np.array(heli.state()), target)
            v = u_trim - K_loop @ d
            for i, off in exp.offsets(t, exp.amplitude * amplitude).items():
                v[i] += off
            u = quant(v, bounds)
            heli.step(tuple(u))
        rows_u[k] = u
        rows_y[k] = heli.outputs()
        if heli.on_ground:
            raise UserError(f"experiment {name}: the helicopter touched the ground after {t:.1f} s "
                            f"(start higher with --altitude, or lower --amplitude)")
        if not np.all(np.isfinite(rows_y[k])):
            raise UserError(f"experiment {name}: the flight diverged after {t:.1f} s (lower --amplitude)")
    rng = np.random.default_rng(seed)
    cols = {}
    for i, nm in enumerate(INPUT_NAMES):
        cols[nm] = rows_u[:, i].copy()
    for j, nm in enumerate(OUTPUT_NAMES):
        values = from_model_units(nm, rows_y[:, j])
        std = (noise or {}).get(nm, 0.0)
        if std:
            values = values + rng.normal(0.0, std, n)
        if nm == "Bz":
            values = np.arctan2(np.sin(values), np.cos(values))
        cols[nm] = values
    meta = {"experiment": name, "period_s": repr(period_s), "seed": str(seed),
            "noise": ",".join(f"{k}={v:g}" for k, v in sorted((noise or {}).items())) or "none",
            "generator": "hero-sitl sitl-tools experiment"}
    return FlightLog(t=np.arange(n) * period_s, columns=cols, meta=meta, source=name)


def fly_all(vehicle, design_params, period_s, control, **kw) -> dict[str, FlightLog]:
    """Every experiment, each with its own seed (``seed + number``)."""
    seed = kw.pop("seed", 0)
    return {name: fly_experiment(name, vehicle, design_params, period_s, control, seed=seed + e.number, **kw)
            for name, e in EXPERIMENTS.items()}


# -- command line -----------------------------------------------------------------------------------

def _noise_arg(text: str) -> dict[str, float]:
    try:
        return parse_noise(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__
    parser.add_argument("name", choices=[*EXPERIMENTS, "all"], metavar="NAME",
                        help="one of: " + ", ".join(EXPERIMENTS) + "; or all")
    parser.add_argument("--out", metavar="FILE.csv",
                        help="the log to write (default NAME.csv; with 'all', a folder to write "
                             "the eight logs into, default the current one)")
    parser.add_argument("--rrd", action="store_true", help="also write each log as an .rrd recording")
    parser.add_argument("--params", metavar="FILE.toml",
                        help="the vehicle to fly: a configuration whose [model] section replaces the "
                             "design model's parameters (default: fly the design model itself)")
    parser.add_argument("--config", metavar="FILE.toml",
                        help="the design model, period and LQR weights the pilot knows (default: built-in)")
    parser.add_argument("--period", type=int, metavar="MS", help="control period in ms (default 50)")
    parser.add_argument("--duration", type=positive, default=60.0, metavar="S",
                        help="logged time per experiment (default 60 s)")
    parser.add_argument("--warmup", type=float, default=60.0, metavar="S",
                        help="unlogged hover in which the pilot finds the trim (default 60 s)")
    parser.add_argument("--altitude", type=positive, default=20.0, metavar="M", help="hover height (default 20 m)")
    parser.add_argument("--amplitude", type=positive, default=1.0, metavar="X",
                        help="scale of the manoeuvre's excitation (default 1)")
    parser.add_argument("--noise", type=_noise_arg, default={}, metavar="SPEC",
                        help="sensor noise on the logged outputs: 'typical', or NAME=STD,... "
                             "(x y z m, vx vy vz m/s, Bx By Bz rad, Wx Wy Wz rad/s, Wr rpm; groups "
                             "position, velocity, attitude, rate, rotor); default none")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the noise (default 0)")


def _vehicle(args, config):
    from sitl.runtime.config import load_config

    if args.params is None:
        return config.model
    return load_config(args.params).model


def run(args: argparse.Namespace) -> int:
    from sitl.runtime.config import load_config
    from sitl.runtime.participant import UserError
    from tools._common import output_path
    from tools.flightlog import write_csv

    config = load_config(args.config)
    if args.period is not None:
        config = config.override("dsp", period_ms=args.period)
    vehicle = _vehicle(args, config)
    if args.warmup < 0 or not math.isfinite(args.warmup):
        raise UserError(f"--warmup {args.warmup}: must be >= 0")
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    if args.name == "all":
        folder = Path(args.out or ".")
        if not folder.is_dir():
            raise UserError(f"--out {folder}: with 'all', give an existing folder")
        paths = {n: folder / f"{n}.csv" for n in names}
    else:
        paths = {args.name: output_path(args.out or f"{args.name}.csv", "--out")}
    kw = dict(duration_s=args.duration, warmup_s=args.warmup, altitude_m=args.altitude,
              amplitude=args.amplitude, noise=args.noise)
    for name in names:
        exp = EXPERIMENTS[name]
        log = fly_experiment(name, vehicle, config.model, config.period_s, config.control,
                             seed=args.seed + exp.number, **kw)
        path = paths[name]
        write_csv(path, log)
        extra = ""
        if args.rrd:
            try:
                from tools.import_log import import_log
            except ImportError:  # pragma: no cover - ships with the tools
                raise UserError("--rrd needs sitl-tools import-log (sitl.runtime.recording)") from None
            rrd = path.with_suffix(".rrd")
            import_log(path, rrd)
            extra = f" and {rrd}"
        y = log.columns
        print(f"experiment {exp.number}, {exp.title} (identifies {exp.identifies}): "
              f"{len(log)} rows, {log.t[-1]:.1f} s -> {path}{extra}")
        print(f"  altitude {y['z'].min():.2f}..{y['z'].max():.2f} m, heading "
              f"{math.degrees(y['Bz'].min()):.0f}..{math.degrees(y['Bz'].max()):.0f} deg, "
              f"rotor {y['Wr'].min():.0f}..{y['Wr'].max():.0f} rpm, noise {log.meta['noise']}")
    return 0
