"""The batch engine: N independent vehicles flying one waypoint list, stepped together as arrays.

What one vehicle of a batch does is exactly what ``sitl-tools fly`` does with
one :class:`~sitl.core.vehicle.Vehicle`: take off, the pattern pilot pushing
waypoints as flow control allows, the DSP's waypoint sequencing (pass-through
when the next waypoint is queued and the turn is gentle), the two-phase
guidance, the exact-kappa LQR with ``satura``, the MARVIN plant with its
servo lag, and the tracking metrics of the fly tool. Each vehicle has its own
model parameters (and so its own LQR gain), waypoint speed and timeout.

The equations exist twice -- in the single-vehicle Python and in the C kernel
``batch_kernel.c`` that steps the arrays -- written line by line in the same
order, compiled without fast-math or FMA contraction so every operation
rounds as Python's floats do; ``tests/test_batch.py`` flies the same runs
through both and checks they agree to 1e-6 m over whole flights. Why C and not
numpy is measured in ``bench/bench_batch.py`` (README, "Fleets and campaigns").

The kernel is compiled once per source version with the system C compiler
(``cc``, or ``$CC``) into ``$XDG_CACHE_HOME/hero-sitl`` (default
``~/.cache/hero-sitl``); without a compiler :class:`BatchUnavailable` says so.

Limits (refused with a ValueError, not approximated): the ``marvin`` model
with ``kappa = "exact"``. The white-noise gusts (``[disturbance]
gust_mm_s2``) are drawn from each vehicle's own generator -- the airframe's
stream of :func:`sitl.runtime.simulation.random_streams` -- in blocks of
:data:`GUST_BLOCK` steps (a block of draws is the same numbers as that many
draws of one step), so a batch vehicle meets the gusts its single-vehicle
twin meets. Sensor noise only decorates reports, so it does not matter here.

Memory: :attr:`BatchFlight.bytes_per_vehicle` (state, parameters and gains;
the waypoint list is shared): 1,008 bytes for MARVIN.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.controller import NEGLIGIBLE_GAIN
from model.guidance import ACCEL_MM_S2, YAW_LEAD_STEPS, Z_LEAD_MM
from model.kappa import ExactKappa, weights
from model.params import ControlParams, GuidanceParams, HelicopterParams
from model.units import RAD_PER_STEP, normalize_steps
from sitl.core.vehicle import PASS_THROUGH_TURN_DEG

__all__ = ["BatchFlight", "BatchResults", "BatchUnavailable", "load_kernel",
           "S_FIELDS", "I_FIELDS", "P_FIELDS", "G_FIELDS"]

S_FIELDS = ("X", "Y", "Z", "VX", "VY", "VZ", "BX", "BY", "BZ", "WX", "WY", "WZ", "WR",
            "UA0", "UA1", "UA2", "UA3", "UA4", "U0", "U1", "U2", "U3", "U4", "COS_YAW", "SIN_YAW",
            "RX", "RY", "RZ", "RYAW", "RVX", "RVY", "RVZ", "TX", "TY", "TZ", "TYAW", "ACCEPT", "CARROT", "SPEED",
            "START_X", "START_Y", "LEG_X", "LEG_Y", "ERR_MAX", "ERR_SUM")
"""Per-vehicle float64 state (the plant's 13 outputs first, model units)."""
I_FIELDS = ("GMODE", "GPHASE", "ARRIVED", "PASS", "VPHASE", "ACTIVE", "PUSHED", "POPPED", "REACHED", "STEPS",
            "START_STEP", "FINISH_STEP", "SATURATED", "SAT_COUNT", "TRACKED", "TIMEOUT_STEPS", "HAS_LEG",
            "ON_GROUND", "DRAW")
"""Per-vehicle int32 state."""
P_FIELDS = ("K1", "K2", "E1", "E7", "E8", "ALPHA", "C_LIFT", "GT", "C_YAW_COL", "C_YAW_TAIL", "SPH_NEUTRAL",
            "C_SIDE", "RX", "RY", "G", "HOVER_RPM", "UH0", "UH1", "UH2", "UH3", "UH4",
            "IDLE0", "IDLE1", "IDLE2", "IDLE3", "IDLE4", "WP_SPEED", "GUST")
"""Per-vehicle float64 parameters (the plant's derived constants, u^h, idle inputs, waypoint speed)."""
G_FIELDS = ("T", "CLIMB_RATE", "YAW_RATE", "TOL_Z", "TOL_XY", "HEADING_TOL", "SPEED_CAP", "MAX_LEAD", "ACCEL",
            "Z_LEAD", "YAW_LEAD", "MAX_POS_ERR", "MAX_VEL_ERR", "LO0", "LO1", "LO2", "LO3", "LO4",
            "HI0", "HI1", "HI2", "HI3", "HI4", "CAPACITY", "PASS_COS", "DEFAULT_SPEED")
"""Shared float64 settings (guidance, control limits, input bounds, buffer)."""
GAINS = 5 * 11
"""At most this many gains per vehicle (the control law keeps 35 of them for MARVIN)."""
GUST_BLOCK = 32
"""Gust draws held per vehicle (3 x 8 bytes each) between refills from its generator."""

_MODES = {"idle": 0, "hold": 1, "vertical": 2, "goto": 3}
_LANDED, _TAKING_OFF, _FLYING, _DONE = 0, 1, 2, 3
_SOURCE = Path(__file__).with_name("batch_kernel.c")


class BatchUnavailable(RuntimeError):
    """The C kernel cannot be built here (no C compiler); the message says what failed."""


def _header() -> str:
    lines = [f"#define S_{name} {k}" for k, name in enumerate(S_FIELDS)]
    lines += [f"#define I_{name} {k}" for k, name in enumerate(I_FIELDS)]
    lines += [f"#define P_{name} {k}" for k, name in enumerate(P_FIELDS)]
    lines += [f"#define G_{name} {k}" for k, name in enumerate(G_FIELDS)]
    lines += [f"#define S_COUNT {len(S_FIELDS)}", f"#define I_COUNT {len(I_FIELDS)}", f"#define P_COUNT {len(P_FIELDS)}"]
    return "\n".join(lines) + "\n"


_FLAGS = ("-O2", "-std=gnu11", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off")


def load_kernel() -> ctypes.CDLL:
    """The compiled kernel (built on first use, cached by the hash of its source and flags)."""
    source = _header() + _SOURCE.read_text(encoding="utf-8")
    cc = os.environ.get("CC", "cc")
    digest = hashlib.sha256((source + " ".join(_FLAGS) + cc).encode()).hexdigest()[:16]
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hero-sitl"
    lib = cache / f"batch-{digest}.so"
    if not lib.exists():
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            src = Path(tmp) / "batch_kernel.c"
            src.write_text(source, encoding="utf-8")
            out = Path(tmp) / "batch.so"
            try:
                done = subprocess.run([cc, *_FLAGS, "-o", str(out), str(src), "-lm"], capture_output=True, text=True)
            except OSError as exc:
                raise BatchUnavailable(f"the batch engine needs a C compiler ({cc}): {exc.strerror}") from None
            if done.returncode != 0:
                raise BatchUnavailable(f"compiling the batch kernel with {cc} failed: {done.stderr.strip()[:500]}")
            os.replace(out, lib)  # atomic: concurrent workers may build it at once
    dll = ctypes.CDLL(str(lib))
    f = dll.batch_step
    f.restype = ctypes.c_int64
    f.argtypes = ([ctypes.c_int64, ctypes.c_int32] + [ctypes.c_void_p] * 8 + [ctypes.c_int32, ctypes.c_void_p,
                                                                               ctypes.c_int32])
    return dll


@dataclass(frozen=True)
class BatchResults:
    """The fly tool's metrics of every vehicle (arrays of length N); see :class:`tools.fly.FlightResult`."""

    completed: np.ndarray
    max_tracking_error_m: np.ndarray
    mean_tracking_error_m: np.ndarray
    duration_s: np.ndarray
    flight_time_s: np.ndarray
    saturated_fraction: np.ndarray
    steps: np.ndarray


def _plant_constants(p: HelicopterParams, T: float) -> dict[str, float]:
    # the same expressions as HelicopterModel.set_params
    return {"K1": p.k1, "K2": p.k2, "E1": p.E1, "E7": p.E7, "E8": p.E8, "ALPHA": p.servo_alpha,
            "C_LIFT": p.E3 * p.gravity * T / (p.spc_max * p.E2), "GT": p.gravity * T,
            "C_YAW_COL": p.E9 * 4096 * T / (p.E6 * p.k3 * p.spc_max), "C_YAW_TAIL": p.E9 * 4096 * T / p.sph_max,
            "SPH_NEUTRAL": p.k4 * p.sph_max, "C_SIDE": p.gravity / (p.E10 * p.k4 * p.sph_max),
            "RX": p.E4x / p.E5x, "RY": p.E4y / p.E5y, "G": p.gravity, "HOVER_RPM": p.E6,
            **{f"UH{k}": float(v) for k, v in enumerate(p.hover_inputs)},
            **{f"IDLE{k}": float(v) for k, v in enumerate((float(p.spc_min), 0.0, 0.0, float(p.E8),
                                                            float(p.sth_min)))}}


def _gain(p: HelicopterParams, T: float, control: ControlParams) -> np.ndarray:
    """K(0) as the compiled control law uses it: negligible terms are exact zeros (left out)."""
    K = np.array(ExactKappa(p, T, *weights(control)).K0, dtype=np.float64)
    scale = np.abs(K).max(axis=1, keepdims=True)
    K[np.abs(K) <= NEGLIGIBLE_GAIN * scale] = 0.0
    return K


class BatchFlight:
    """N vehicles, each taking off from its home (model frame origin, yaw ``yaw_steps``) and flying
    ``waypoints`` (model frame mm; heading steps or None; acceptance mm or None).

    Parameters
    ----------
    params
        One :class:`HelicopterParams` for all, or one per vehicle (each gets its own LQR gain).
    speeds_mm_s, timeouts_s
        The waypoint speed and the give-up time of each vehicle (scalars broadcast).
    gusts_mm_s2, gust_rngs
        Each vehicle's white-noise gust sigma (``[disturbance] gust_mm_s2``; scalar broadcast) and,
        where it is not 0, the generator its gusts are drawn from.
    path_mm
        The polyline the tracking error is measured against (``tools.fly``: home at the pattern's
        altitude, then the waypoints); None with ``track=False``.
    """

    def __init__(self, params: HelicopterParams | Sequence[HelicopterParams], count: int, *,
                 control: ControlParams, guidance: GuidanceParams, period_s: float,
                 waypoints: Sequence[tuple[float, float, float, float | None, float | None]],
                 speeds_mm_s, timeouts_s, takeoff_height_mm: float, buffer_capacity: int,
                 default_speed_mm_s: float, path_mm=None, track: bool = True, yaw_steps: float = 0.0,
                 gusts_mm_s2=0.0, gust_rngs: Sequence[np.random.Generator] | None = None) -> None:
        if control.kappa != "exact":
            raise ValueError(f"the batch engine flies kappa = 'exact', not {control.kappa!r}")
        params_list = [params] * count if isinstance(params, HelicopterParams) else list(params)
        if len(params_list) != count:
            raise ValueError(f"{len(params_list)} parameter sets for {count} vehicles")
        if not waypoints:
            raise ValueError("a batch flight needs at least one waypoint")
        self.count = n = count
        self.period_s = T = period_s
        self._kernel = load_kernel()
        # one row per vehicle (array of structures: the kernel reads one vehicle's fields together)
        self._state = np.zeros((n, len(S_FIELDS)))
        self._flags = np.zeros((n, len(I_FIELDS)), dtype=np.int32)
        self._params = np.zeros((n, len(P_FIELDS)))
        self.S, self.I, self.P = self._state.T, self._flags.T, self._params.T
        s, i, pp = self._s, self._i, self._p
        cache: dict[HelicopterParams, tuple[dict, np.ndarray]] = {}
        for p in params_list:
            if p not in cache:
                cache[p] = (_plant_constants(p, T), _gain(p, T, control))
        # the gains kept by any vehicle, row by row; each vehicle's row of _gains holds its values there
        kept = np.zeros((5, 11), dtype=bool)
        for _, gain in cache.values():
            kept |= gain != 0.0
        rows, cols = np.nonzero(kept)
        self._terms = np.concatenate([np.searchsorted(rows, np.arange(6)), cols]).astype(np.int32)
        self._gains = np.zeros((n, len(cols)))
        for k, p in enumerate(params_list):
            consts, gain = cache[p]
            for name, value in consts.items():
                self.P[pp[name], k] = value
            self._gains[k] = gain[rows, cols]
        self.P[pp["WP_SPEED"]] = np.broadcast_to(np.asarray(speeds_mm_s, dtype=np.float64), (n,))
        self.P[pp["GUST"]] = gust = np.broadcast_to(np.asarray(gusts_mm_s2, dtype=np.float64), (n,))
        self._gusty = np.flatnonzero(gust)
        if len(self._gusty) and (gust_rngs is None or len(gust_rngs) != n):
            raise ValueError("gusts need one generator per vehicle (gust_rngs)")
        self._gust_rngs = gust_rngs
        self._gusts = np.zeros((n if len(self._gusty) else 1, GUST_BLOCK, 3))
        g = guidance
        p0 = params_list[0]
        bounds = p0.input_bounds
        if any(q.input_bounds != bounds for q in params_list):
            raise ValueError("every vehicle of a batch has the same input ranges")
        shared = {"T": T, "CLIMB_RATE": g.climb_rate_mm_s, "YAW_RATE": g.yaw_rate_steps_s, "TOL_Z": g.tolerance_z_mm,
                  "TOL_XY": g.tolerance_xy_mm, "HEADING_TOL": g.heading_tolerance_steps,
                  "SPEED_CAP": g.speed_cap_mm_s, "MAX_LEAD": g.max_lead_mm, "ACCEL": ACCEL_MM_S2,
                  "Z_LEAD": Z_LEAD_MM, "YAW_LEAD": YAW_LEAD_STEPS, "MAX_POS_ERR": control.max_position_error_mm,
                  "MAX_VEL_ERR": control.max_velocity_error_mm_s,
                  **{f"LO{k}": float(lo) for k, (lo, _) in enumerate(bounds)},
                  **{f"HI{k}": float(hi) for k, (_, hi) in enumerate(bounds)},
                  "CAPACITY": float(buffer_capacity), "PASS_COS": math.cos(math.radians(PASS_THROUGH_TURN_DEG)),
                  "DEFAULT_SPEED": float(default_speed_mm_s)}
        self.G = np.array([shared[name] for name in G_FIELDS], dtype=np.float64)
        self.W = np.array([(x, y, z, math.nan if h is None else normalize_steps(h), math.nan if a is None else a)
                           for x, y, z, h, a in waypoints], dtype=np.float64)
        self.m = len(self.W)
        self.track = bool(track)
        if track and path_mm is None:
            raise ValueError("track=True needs the path the tracking error is measured against")
        self.path = np.ascontiguousarray(np.zeros((2, 3)) if path_mm is None else np.asarray(path_mm, np.float64))
        # the plant at home on the ground (MarvinAirframe.__init__), then Vehicle.take_off (guidance.vertical)
        S = self.S
        yaw = normalize_steps(float(yaw_steps))
        S[s["BZ"]] = yaw
        S[s["WR"]] = self.P[pp["HOVER_RPM"]]
        for k in range(5):
            S[s[f"UA{k}"]] = self.P[pp[f"IDLE{k}"]]
            S[s[f"U{k}"]] = self.P[pp[f"IDLE{k}"]]
        S[s["COS_YAW"]], S[s["SIN_YAW"]] = math.cos(yaw * RAD_PER_STEP), math.sin(yaw * RAD_PER_STEP)
        S[s["RYAW"]] = yaw
        S[s["TZ"]] = takeoff_height_mm
        S[s["TYAW"]] = yaw
        S[s["ACCEPT"]] = math.nan
        I = self.I
        I[i["GMODE"]] = _MODES["vertical"]
        I[i["GPHASE"]] = 1
        I[i["VPHASE"]] = _TAKING_OFF
        I[i["ACTIVE"]] = -1
        I[i["START_STEP"]] = -1
        I[i["FINISH_STEP"]] = -1
        I[i["ON_GROUND"]] = 1
        I[i["DRAW"]] = GUST_BLOCK  # used up: the first draw refills
        period_ms = round(T * 1000)
        timeouts = np.broadcast_to(np.asarray(timeouts_s, dtype=np.float64), (n,))
        I[i["TIMEOUT_STEPS"]] = [_timeout_steps(t, period_ms) for t in timeouts]
        self._args = [ctypes.c_void_p(a.ctypes.data) for a in (self._state, self._flags, self._params, self.G,
                                                                self._gains, self._terms, self.W, self.path)]

    _s = {name: k for k, name in enumerate(S_FIELDS)}
    _i = {name: k for k, name in enumerate(I_FIELDS)}
    _p = {name: k for k, name in enumerate(P_FIELDS)}

    @property
    def bytes_per_vehicle(self) -> float:
        """The arrays the engine holds per vehicle, bytes."""
        return (self._state.nbytes + self._flags.nbytes + self._params.nbytes + self._gains.nbytes
                + self._gusts.nbytes) / self.count

    def step(self) -> int:
        """One control period of every vehicle still flying; how many there were."""
        if len(self._gusty):
            draw = self._flags[self._gusty, self._i["DRAW"]]
            for k in self._gusty[draw >= GUST_BLOCK]:  # each step uses at most one draw
                self._gusts[k] = self._gust_rngs[k].normal(0.0, self.P[self._p["GUST"], k], (GUST_BLOCK, 3))
                self._flags[k, self._i["DRAW"]] = 0
        return int(self._kernel.batch_step(self.count, self.m, *self._args, int(self.track),
                                           ctypes.c_void_p(self._gusts.ctypes.data), GUST_BLOCK))

    def run(self) -> int:
        """Step until every vehicle finished or gave up; the number of steps taken."""
        k = 0
        while self.step():
            k += 1
        return k

    def outputs(self) -> np.ndarray:
        """The 13 outputs of every vehicle, (N, 13), model units (as ``Airframe.outputs``)."""
        return self.S[:13].T.copy()

    @property
    def done(self) -> np.ndarray:
        return self.I[self._i["VPHASE"]] == _DONE

    def results(self) -> BatchResults:
        """The fly tool's metrics per vehicle (valid once :meth:`run` returned)."""
        I, S, i, s = self.I, self.S, self._i, self._s
        period_ms = round(self.period_s * 1000)
        steps = I[i["STEPS"]].astype(np.int64)
        finish = I[i["FINISH_STEP"]].astype(np.int64)
        start = I[i["START_STEP"]].astype(np.int64)
        tracked = I[i["TRACKED"]].astype(np.int64)
        completed = finish >= 0
        end_ms = np.where(completed, finish, steps) * period_ms
        start_ms = np.where(start >= 0, start, 0) * period_ms
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(tracked > 0, S[s["ERR_SUM"]] / tracked, np.nan) / 1e3
        return BatchResults(
            completed=completed, max_tracking_error_m=np.where(tracked > 0, S[s["ERR_MAX"]] / 1e3, np.nan),
            mean_tracking_error_m=mean, duration_s=steps * period_ms / 1000.0,
            flight_time_s=(end_ms - start_ms) / 1e3,
            saturated_fraction=I[i["SAT_COUNT"]] / np.maximum(1, tracked), steps=steps)


def _timeout_steps(timeout_s: float, period_ms: int) -> int:
    """The first step count whose time ``steps * period_ms / 1000.0`` is >= ``timeout_s`` (the pilot's test)."""
    k = max(0, math.ceil(timeout_s * 1000.0 / period_ms) - 2)
    while k * period_ms / 1000.0 < timeout_s:
        k += 1
    return k
