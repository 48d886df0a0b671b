"""Drop-in compiled twins of the MARVIN airframe's per-step physics: plant, control law, sensors,
Kalman estimator and wind (the C in ``model/kernel/{plant,law,sensors,estimator,wind}.c``).

Each class takes its Python twin's constructor arguments and offers the attributes and
methods the rest of the code uses; its state lives in one flat float64 array (slots
named in ``model/kernel/*_layout.py``) and its constants in a second one, so a batch can
own big ``N x COUNT`` arrays and hand each object its rows (``state=`` / ``constants=``
keywords: 1-D C-contiguous float64 views, written in place). Without them each object
allocates its own. The numbers are the Python's, bit for bit (tests/test_kernel_physics.py).

The C functions are called through ctypes with their argument types set once and the
arrays' addresses cached; :class:`~model.kernel.build.KernelUnavailable` is raised when
the kernel cannot be built (the caller then uses the Python classes), and also when a
configuration is outside what the compiled twin holds (a GPS latency beyond its queues,
a gain not of ExactKappa), saying which.

Noise: the sensors and the turbulence consume rows of unit normal deviates from a block in
their state; the wrapper refills the block from the same numpy Generator the Python twin
would draw from, in the same row shape, when the C says it is running out (numpy fills
sequentially, so the deviates are the very same numbers at any block size).
"""

from __future__ import annotations

import ctypes
import functools
import math
import struct

import numpy as np

from model.estimator import (CALM_ABOVE, CALM_BELOW, EstimatorParams, OnBoardModelEstimator, gps_spread, gps_variances,
                             innovation_weight, kalman_gains, rotor_decay)
from model.helicopter import NO_ACTUATOR_FAULTS, ActuatorFaults
from model.kappa import ExactKappa, Kappa
from model.kernel import estimator_layout, law_layout, plant_layout, sensors_layout, wind_layout
from model.kernel.build import KernelUnavailable, load_library
from model.controller import NEGLIGIBLE_GAIN, satura, take_law_settings
from model.params import ControlParams, HelicopterParams
from model.sensors import NO_SENSOR_FAULTS, SensorFaults, SensorParams
from model.units import W360, normalize_steps
from model.wind import (FT_M, HEIGHT_QUANTUM_M, KNOT_M_S, MIN_AIRSPEED_M_S, TURBULENCE_W20_KT, Gust, WindParams,
                        mean_wind_mm_s)

__all__ = ["CompiledHelicopterModel", "CompiledLqrController", "CompiledSensorSuite", "CompiledKalmanEstimator",
           "CompiledWindField", "library"]

_P, _PC = plant_layout.STATE, plant_layout.CONST
_L, _LC = law_layout.STATE, law_layout.CONST
_S, _SC = sensors_layout.STATE, sensors_layout.CONST
_E, _EC = estimator_layout.STATE, estimator_layout.CONST
_W, _WC = wind_layout.STATE, wind_layout.CONST
_G = wind_layout.GUST

_vp, _d, _i, _l = ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_long
_SIGNATURES = {
    "hero_plant_step": (None, [_vp, _vp, _vp]),
    "hero_plant_bench": (None, [_vp, _vp, _vp, _l]),
    "hero_law_actuation": (_i, [_vp, _vp, _vp, _vp, _vp, _i]),
    "hero_law_reset_on_ground": (None, [_vp, _vp, _vp]),
    "hero_law_bench": (None, [_vp, _vp, _vp, _vp, _vp, _l]),
    "hero_sensors_measure": (_i, [_vp, _vp, _vp]),
    "hero_sensors_bench": (None, [_vp, _vp, _vp, _l]),
    "hero_estimator_update": (_i, [_vp, _vp, _vp, _vp, _vp, _vp, _vp]),
    "hero_estimator_bench": (None, [_vp, _vp, _vp, _vp, _vp, _vp, _vp, _l]),
    "hero_wind_sample": (_i, [_vp, _vp, _d, _d, _d, _d, _vp]),
    "hero_wind_add_gust": (_i, [_vp, _d, _d, _d, _d, _d]),
    "hero_wind_bench": (None, [_vp, _vp, _d, _d, _d, _l]),
    "hero_hypot": (_d, [_d, _d]),
    "hero_sincos_steps_array": (None, [_vp, _vp, _vp, _l]),
    "hero_sincos_steps_lanes": (None, [_vp, _vp, _vp, _l]),
}
_READY: list[ctypes.CDLL] = []
# struct moves many doubles between Python and a ctypes buffer faster than slicing it
_pack5, _pack27 = struct.Struct("5d").pack_into, struct.Struct("27d").pack_into
_unpack3, _unpack5 = struct.Struct("3d").unpack_from, struct.Struct("5d").unpack_from
_unpack11, _unpack13 = struct.Struct("11d").unpack_from, struct.Struct("13d").unpack_from


def library() -> ctypes.CDLL:
    """The compiled kernel with the physics functions' argument types set (once)."""
    if not _READY:
        lib = load_library()
        for name, (restype, argtypes) in _SIGNATURES.items():
            f = getattr(lib, name)
            f.restype, f.argtypes = restype, argtypes
        _READY.append(lib)
    return _READY[0]


class _Slots:
    """A float64 array (given, or allocated with ``count`` slots) and a ctypes view of it.

    ``array`` is the numpy array; ``view`` reads and writes slots as Python floats;
    ``address`` is what the C functions take.
    """

    __slots__ = ("array", "view", "address")

    def __init__(self, count: int, array: np.ndarray | None = None, name: str = "state") -> None:
        if array is None:
            array = np.zeros(count)
        elif not (isinstance(array, np.ndarray) and array.dtype == np.float64 and array.ndim == 1
                  and array.flags.c_contiguous and array.flags.writeable and len(array) >= count):
            raise ValueError(f"{name} must be a writeable 1-D C-contiguous float64 array of >= {count} slots")
        self.array = array
        self.view = (ctypes.c_double * len(array)).from_address(array.ctypes.data)
        self.address = array.ctypes.data

    def moved(self, count: int, array: np.ndarray, name: str = "state") -> "_Slots":
        """Slots in ``array`` (as the constructor takes it) holding this one's first ``count`` values."""
        slots = _Slots(count, array, name)
        slots.array[:count] = self.array[:count]
        return slots


def _slot(index: int, doc: str = "") -> property:
    def get(self):
        return self._s.view[index]

    def put(self, value):
        self._s.view[index] = value

    return property(get, put, doc=doc)


# -- the plant ---------------------------------------------------------------------------------


class CompiledHelicopterModel:
    """model.helicopter.HelicopterModel in C: the same constructor, attributes and methods.

    ``state`` / ``constants``: arrays of ``PLANT_COUNT`` / ``PLANTC_COUNT`` slots to live in.
    """

    def __init__(self, params: HelicopterParams, period_s: float, *, x: float = 0.0, y: float = 0.0,
                 z: float = 0.0, yaw_steps: float = 0.0, rotor_rpm: float | None = None,
                 inputs: tuple[float, ...] | None = None, state: np.ndarray | None = None,
                 constants: np.ndarray | None = None) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period must be a finite number of seconds > 0, got {period_s!r}")
        self._lib = library()
        self._s = _Slots(len(_P), state)
        self._c = _Slots(len(_PC), constants, "constants")
        self._u = (ctypes.c_double * 5)()
        self._shared_constants = False
        self.on_move = None
        """Called (no arguments) after :meth:`set_params` gave shared constants up for a copy of its own:
        whoever holds the arrays' addresses re-reads them."""
        self._bind()
        self.period_s = period_s
        self.set_params(params)
        v = self._s.view
        v[0:len(_P)] = [0.0] * len(_P)
        v[_P["TRIG_BZ"]] = math.nan  # no step has computed a yaw's cosine and sine yet
        v[_P["X"]], v[_P["Y"]], v[_P["Z"]] = float(x), float(y), float(z)
        v[_P["BZ"]] = normalize_steps(float(yaw_steps))
        v[_P["WR"]] = float(params.E6 if rotor_rpm is None else rotor_rpm)
        self.u_applied = params.hover_inputs if inputs is None else inputs
        v[_P["ON_GROUND"]] = float(z) <= 0.0
        self._faults = NO_ACTUATOR_FAULTS
        self.faults = NO_ACTUATOR_FAULTS

    def _bind(self) -> None:
        self._step = functools.partial(self._lib.hero_plant_step, self._s.address, self._c.address,
                                       ctypes.addressof(self._u))

    def relocate(self, state: np.ndarray | None = None, constants: np.ndarray | None = None, *,
                 shared: bool = False) -> None:
        """Live in ``state`` / ``constants`` from now on (arrays as the constructor takes; the values
        are copied). ``shared``: other plants of the same parameters read the same constants, so
        :meth:`set_params` first gives this one a copy of its own (and calls :attr:`on_move`).
        Whoever passes the addresses to C (model.kernel.airframe) re-reads them."""
        if state is not None:
            self._s = self._s.moved(len(_P), state)
        if constants is not None:
            self._c = self._c.moved(len(_PC), constants, "constants")
            self._shared_constants = shared
        self._bind()

    def set_params(self, params: HelicopterParams) -> None:
        """Use ``params`` from the next step on (the state is kept): HelicopterModel.set_params' constants."""
        if self._shared_constants:
            self.relocate(constants=np.zeros(len(_PC)))
            if self.on_move is not None:
                self.on_move()
        self.params = p = params
        T = self.period_s
        c = self._c.view
        values = {
            "T": T, "ALPHA": p.servo_alpha, "DRAG": p.drag_per_s, "G": p.gravity, "GT": p.gravity * T,
            "C_LIFT": p.E3 * p.gravity * T / (p.spc_max * p.E2),
            "C_YAW_COL": p.E9 * W360 * T / (p.E6 * p.k3 * p.spc_max),
            "C_YAW_TAIL": p.E9 * W360 * T / p.sph_max,
            "SPH_NEUTRAL": p.k4 * p.sph_max, "C_SIDE": p.gravity / (p.E10 * p.k4 * p.sph_max),
            "RX": p.E4x / p.E5x, "RY": p.E4y / p.E5y, "E1": p.E1, "E7": p.E7, "E8": p.E8, "K1": p.k1, "K2": p.k2,
            "SPH_MIN": float(p.sph_min),
        }
        for name, value in values.items():
            c[_PC[name]] = value

    def step(self, u) -> None:
        """Advance one period with commanded inputs ``u`` = (spc, spx, spy, sph, sth)."""
        _pack5(self._u, 0, *u)
        self._step()

    x = _slot(_P["X"])
    y = _slot(_P["Y"])
    z = _slot(_P["Z"])
    vx = _slot(_P["VX"])
    vy = _slot(_P["VY"])
    vz = _slot(_P["VZ"])
    Bx = _slot(_P["BX"])
    By = _slot(_P["BY"])
    Bz = _slot(_P["BZ"])
    Wx = _slot(_P["WX"])
    Wy = _slot(_P["WY"])
    Wz = _slot(_P["WZ"])
    Wr = _slot(_P["WR"])
    touchdown_mm_s = _slot(_P["TOUCHDOWN"], "Vertical speed (mm/s, <= 0) of the last step's touchdown, 0 if none.")

    @property
    def on_ground(self) -> bool:
        return self._s.view[_P["ON_GROUND"]] != 0.0

    @on_ground.setter
    def on_ground(self, value: bool) -> None:
        self._s.view[_P["ON_GROUND"]] = bool(value)

    @property
    def u_applied(self) -> list[float]:
        """The inputs the servos apply (a copy; assign a new sequence to change them)."""
        k = _P["UA0"]
        return self._s.view[k:k + 5]

    @u_applied.setter
    def u_applied(self, inputs) -> None:
        k = _P["UA0"]
        self._s.view[k:k + 5] = [float(v) for v in inputs]

    @property
    def wind_mm_s(self) -> tuple[float, float, float]:
        k = _P["WIND_X"]
        return tuple(self._s.view[k:k + 3])

    @wind_mm_s.setter
    def wind_mm_s(self, air) -> None:
        k = _P["WIND_X"]
        self._s.view[k:k + 3] = air

    @property
    def faults(self) -> ActuatorFaults:
        return self._faults

    @faults.setter
    def faults(self, faults: ActuatorFaults) -> None:
        self._faults = faults
        v = self._s.view
        v[_P["FAULTED"]] = faults is not NO_ACTUATOR_FAULTS  # the Python tests identity: that path rounds apart
        v[_P["STUCK_MASK"]] = sum(1 << i for i in faults.stuck)
        v[_P["SLOW_MASK"]] = sum(1 << i for i in faults.slow)
        v[_P["TAIL_LOST"]] = faults.tail_rotor_lost
        v[_P["ENGINE_OUT"]] = faults.engine_out
        v[_P["SLOW_ALPHA"]] = faults.slow_alpha

    def state(self) -> tuple[float, ...]:
        """The 11 states (x, y, z, vx, vy, vz, Bx, By, Bz, Wz, Wr)."""
        return _unpack11(self._s.view, 0)

    def outputs(self) -> tuple[float, ...]:
        """The 13 outputs (x, y, z, vx, vy, vz, Bx, By, Bz, Wx, Wy, Wz, Wr)."""
        v = _unpack13(self._s.view, 0)
        return (*v[:9], v[11], v[12], v[9], v[10])

    def set_state(self, state) -> None:
        """Overwrite the 11 states (STATE_NAMES order)."""
        values = [float(v) for v in state]
        values[8] = normalize_steps(values[8])
        v = self._s.view
        v[0:11] = values
        v[_P["ON_GROUND"]] = values[2] <= 0.0


# -- the control law ---------------------------------------------------------------------------


class CompiledLqrController:
    """model.controller.LqrController with ExactKappa in C (compile_law's law with K(0) as data).

    ``state`` / ``constants``: arrays of ``LAW_COUNT`` / ``LAWC_COUNT`` slots to live in.
    Raises KernelUnavailable for another kappa (the table and the per-call linearisation
    stay in Python).
    """

    def __init__(self, params: HelicopterParams, kappa: Kappa, period_s: float,
                 control: ControlParams | None = None, servos=None, *, state: np.ndarray | None = None,
                 constants: np.ndarray | None = None) -> None:
        if not isinstance(kappa, ExactKappa):
            raise KernelUnavailable(f"the compiled control law flies ExactKappa only, not {type(kappa).__name__}")
        control = take_law_settings(self, params, kappa, period_s, control)
        lib = library()
        self._reset_on_ground = lib.hero_law_reset_on_ground
        self._s = _Slots(len(_L), state)
        self._c = _Slots(len(_LC), constants, "constants")
        self._io = (ctypes.c_double * 27)()  # state 11, reference 11, feedforward 5
        base = ctypes.addressof(self._io)
        self._io_addresses = (base, base + 8 * 11, base + 8 * 22)
        self._bind()
        self._cmd_offset = 8 * _L["CMD0"]
        self._fill_constants(kappa.K0)
        self._s.view[0:len(_L)] = [0.0] * len(_L)
        self.reset(self.u_hover if servos is None else servos)

    def _bind(self) -> None:
        self._actuate = functools.partial(library().hero_law_actuation, self._s.address, self._c.address,
                                          *self._io_addresses)

    def relocate(self, state: np.ndarray | None = None, constants: np.ndarray | None = None) -> None:
        """Live in ``state`` / ``constants`` from now on (the values are copied). The constants are
        written only when the law is built, so controllers of one design may share one array.
        Whoever passes the addresses to C (model.kernel.airframe) re-reads them."""
        if state is not None:
            self._s = self._s.moved(len(_L), state)
        if constants is not None:
            self._c = self._c.moved(len(_LC), constants, "constants")
        self._bind()

    def _fill_constants(self, K0) -> None:
        c = self._c.view
        n = self.layout.size
        pos, vel = float(self.max_position_error_mm), float(self.max_velocity_error_mm_s)
        lim, ylim = float(self.max_integral_mm_s), float(self.max_integral_yaw_steps_s)
        values = {"N": n, "ALPHA": float(self.alpha), "T": float(self.period_s),
                  "MAX_POS": pos, "MAX_POS2": self.max_position_error_mm ** 2,
                  "MAX_VEL": vel, "MAX_VEL2": self.max_velocity_error_mm_s ** 2,
                  "MAX_INT": lim, "MAX_INT2": lim * lim, "MAX_INT_YAW": ylim, "HOLD": float(self.cyclic_hold)}
        for i, (lo, hi) in enumerate(self.bounds):
            values[f"LO{i}"], values[f"HI{i}"] = lo, hi
        for i, u in enumerate(self.u_hover):
            values[f"UH{i}"] = u
        for name, value in values.items():
            c[_LC[name]] = value
        kept = []  # each input's (column, gain) that compile_law keeps, in column order
        for row in K0:
            row = [float(k) for k in row]
            scale = max(abs(k) for k in row)
            kept.append([(j, k) for j, k in enumerate(row) if abs(k) > NEGLIGIBLE_GAIN * scale])

        def others_columns(solo):
            return sorted({j for i, terms in enumerate(kept) if i != solo for j, _ in terms})

        solo = min(range(5), key=lambda i: (len(others_columns(i)), i))  # the four others share the most
        group = [i for i in range(5) if i != solo]
        stride = law_layout.MAX_STATES
        for name, count in (("SK0", stride), ("SCOL0", stride), ("GK0", 4 * stride), ("GM0", 4 * stride),
                            ("GCOL0", stride)):
            c[_LC[name]:_LC[name] + count] = [0.0] * count
        first = stride - len(kept[solo])  # each part's terms fill its last slots (law_layout.py)
        c[_LC["SOLO"]], c[_LC["SFIRST"]] = solo, first
        for t, (j, k) in enumerate(kept[solo], first):
            c[_LC["SK0"] + t], c[_LC["SCOL0"] + t] = k, j
        columns = others_columns(solo)
        first = stride - len(columns)
        c[_LC["GFIRST"]] = first
        for q, i in enumerate(group):
            c[_LC[f"GROUP{q}"]] = i
            c[_LC[f"GLO{q}"]], c[_LC[f"GHI{q}"]] = self.bounds[i]
            gains = dict(kept[i])
            for t, j in enumerate(columns, first):
                c[_LC["GK0"] + 4 * t + q] = gains.get(j, 0.0)
                c[_LC["GM0"] + 4 * t + q] = law_layout.KEPT if j in gains else 0.0
        for t, j in enumerate(columns, first):
            c[_LC["GCOL0"] + t] = j

    @property
    def saturated(self) -> bool:
        return self._s.view[_L["SATURATED"]] != 0.0

    @property
    def servos(self) -> list[float]:
        """The controller's model of the servos' applied inputs (a copy)."""
        k = _L["SERVO0"]
        return self._s.view[k:k + 5]

    @servos.setter
    def servos(self, values) -> None:
        k = _L["SERVO0"]
        self._s.view[k:k + 5] = [float(v) for v in values]

    @property
    def integrals(self) -> list[float]:
        """The four error integrals (x, y mm s; z mm s; yaw steps s), a copy; assign to set them."""
        k = _L["INT_X"]
        return self._s.view[k:k + 4]

    @integrals.setter
    def integrals(self, values) -> None:
        k = _L["INT_X"]
        self._s.view[k:k + 4] = [float(v) for v in values]

    @property
    def command(self) -> list[float]:
        """The last command sent (5 inputs, as LqrController.command), a copy."""
        return list(_unpack5(self._s.view, self._cmd_offset))

    @command.setter
    def command(self, values) -> None:
        k = _L["CMD0"]
        self._s.view[k:k + 5] = [float(v) for v in values]

    def reset(self, servos) -> None:
        """The servos stand at ``servos`` (5 inputs), commanded there; the integrals start from zero."""
        self.servos = servos
        self.integrals = (0.0, 0.0, 0.0, 0.0)
        self.command = satura([float(v) for v in servos], self.bounds)[0]

    def reset_on_ground(self, command) -> None:
        """The controller is off and ``command`` goes to the servos: follow them, forget the integrals."""
        _pack5(self._io, 8 * 22, *command)
        self._reset_on_ground(self._s.address, self._c.address, self._io_addresses[2])

    def actuation(self, state, reference, feedforward=None, integrate: bool = True) -> list[int]:
        """Integer inputs for ``state`` tracking ``reference`` (both 11 values, STATE_NAMES order)."""
        _pack27(self._io, 0, *state, *reference, *(self.u_hover if feedforward is None else feedforward))
        self._actuate(bool(integrate))
        return list(map(int, _unpack5(self._s.view, self._cmd_offset)))


# -- the sensors -------------------------------------------------------------------------------

_GPS_CODES = sensors_layout.GPS_FAULT_CODES


class CompiledSensorSuite:
    """model.sensors.SensorSuite in C: ``measure(plant)`` of a :class:`CompiledHelicopterModel`.

    ``state`` / ``constants``: arrays of ``SENS_COUNT`` / ``SENSC_COUNT`` slots to live in.
    Raises KernelUnavailable when the GPS latency needs more samples in flight than the
    compiled queue holds (sensors_layout.GPS_QUEUE).
    """

    def __init__(self, params: SensorParams, period_s: float, rng: np.random.Generator, *,
                 state: np.ndarray | None = None, constants: np.ndarray | None = None) -> None:
        lib = library()
        self._measure = lib.hero_sensors_measure
        self.params = params
        self.period_s = period_s
        self._rng = rng
        self.gps_every = params.gps_every_steps(period_s)
        latency = params.gps_latency_steps(period_s)
        if latency // self.gps_every + 1 > sensors_layout.GPS_QUEUE:
            raise KernelUnavailable(f"a GPS latency of {latency} steps at one sample every {self.gps_every} "
                                    f"steps is more than the compiled sensors' {sensors_layout.GPS_QUEUE} samples "
                                    "in flight")
        self._s = _Slots(len(_S), state)
        self._c = _Slots(len(_SC), constants, "constants")
        c = self._c.view
        values = {"SA": params.attitude_noise_steps, "SR": params.rate_noise_steps_s,
                  "BA": params.attitude_bias_steps, "BR": params.rate_bias_steps_s,
                  "ROTOR_NOISE": params.rotor_noise_rpm, "HEIGHT_NOISE": params.height_noise_mm,
                  "POS_NOISE": params.gps_position_noise_mm, "VEL_NOISE": params.gps_velocity_noise_mm_s,
                  "NOISY_FACTOR": params.gps_noisy_factor,
                  "DRIFT_STEP": params.gps_drift_mm_s * math.sqrt(period_s * self.gps_every),
                  "EVERY": self.gps_every, "LATENCY": latency}
        for name, value in values.items():
            c[_SC[name]] = value
        v = self._s.view
        v[0:len(_S)] = [0.0] * len(_S)
        v[_S["ATT_OK"]] = v[_S["ROTOR_OK"]] = v[_S["ON_GROUND"]] = 1.0
        v[_S["ROW"]] = sensors_layout.NOISE_ROWS
        self._faults = NO_SENSOR_FAULTS
        rows, cols = sensors_layout.NOISE_ROWS, sensors_layout.NOISE_COLUMNS
        self._block = self._s.array[_S["NOISE0"]:_S["NOISE0"] + rows * cols].reshape(rows, cols)
        self._draws: dict[int, np.ndarray] = {}  # rows drawn at a refill -> a buffer of that many rows of 12
        self._refill()

    def _refill(self) -> None:
        """Move the unused rows to the front and fill the rest from the generator, rows of 12 as the Python draws."""
        a = self._s.array
        row = int(a[_S["ROW"]])
        block, left = self._block, sensors_layout.NOISE_ROWS - row
        block[:left] = block[row:]
        draws = self._draws.get(row)
        if draws is None:
            draws = self._draws[row] = np.empty((row, sensors_layout.NOISE_ROW_DRAWN))
        self._rng.standard_normal(out=draws)
        block[left:] = draws[:, :sensors_layout.NOISE_COLUMNS]
        a[_S["ROW"]] = 0.0

    @property
    def faults(self) -> SensorFaults:
        return self._faults

    @faults.setter
    def faults(self, faults: SensorFaults) -> None:
        self._faults = faults
        v = self._s.view
        v[_S["FAULT_GPS"]] = _GPS_CODES[faults.gps.value]
        v[_S["FAULT_ATT"]] = faults.attitude
        v[_S["FAULT_ROTOR"]] = faults.rotor_speed

    def measure(self, plant: CompiledHelicopterModel) -> None:
        """This step's readings of ``plant``."""
        s = self._s.address
        left = self._measure(s, self._c.address, plant._s.address)
        if left < sensors_layout.ROWS_PER_STEP:
            self._refill()
            if left < 0:
                self._measure(s, self._c.address, plant._s.address)

    @property
    def gps_new(self) -> bool:
        return self._s.view[_S["GPS_NEW"]] != 0.0

    @property
    def gps(self) -> tuple[float, ...]:
        k = _S["GPS0"]
        return tuple(self._s.view[k:k + 6])

    @property
    def attitude_ok(self) -> bool:
        return self._s.view[_S["ATT_OK"]] != 0.0

    @property
    def attitude(self) -> tuple[float, float, float]:
        k = _S["ATT0"]
        return tuple(self._s.view[k:k + 3])

    @property
    def rates(self) -> tuple[float, float, float]:
        k = _S["RATE0"]
        return tuple(self._s.view[k:k + 3])

    @property
    def rotor_ok(self) -> bool:
        return self._s.view[_S["ROTOR_OK"]] != 0.0

    rotor_rpm = property(lambda self: self._s.view[_S["ROTOR"]])
    height_mm = property(lambda self: self._s.view[_S["HEIGHT"]])

    @property
    def on_ground(self) -> bool:
        return self._s.view[_S["ON_GROUND"]] != 0.0


# -- the estimator -----------------------------------------------------------------------------


class CompiledKalmanEstimator(OnBoardModelEstimator):
    """model.estimator.KalmanEstimator in C, on a :class:`CompiledSensorSuite` and a compiled plant.

    The gains are KalmanEstimator's (computed once in Python). ``state`` / ``constants``:
    arrays of ``EST_COUNT`` / ``ESTC_COUNT + 3 * gps_every`` slots; ``model_constants``: the
    on-board model's ``PLANTC_COUNT`` constants. Raises KernelUnavailable when the GPS latency
    is longer than the compiled history (estimator_layout.HISTORY).
    """

    name = "kalman"

    def __init__(self, heli: HelicopterParams, period_s: float, params: EstimatorParams,
                 sensors: CompiledSensorSuite, *, state: np.ndarray | None = None,
                 constants: np.ndarray | None = None, model_constants: np.ndarray | None = None) -> None:
        if not isinstance(sensors, CompiledSensorSuite):
            raise TypeError("the compiled estimator reads a CompiledSensorSuite")
        self._update = library().hero_estimator_update
        self.heli = heli
        self.period_s = period_s
        self.params = params
        self.sensors = sensors
        latency = sensors.params.gps_latency_steps(period_s)
        if latency + 1 > estimator_layout.HISTORY:
            raise KernelUnavailable(f"a GPS latency of {latency} steps is longer than the compiled estimator's "
                                    f"history of {estimator_layout.HISTORY - 1}")
        (self.k_horizontal, self.k_calm, self.k_vertical_gps, self.k_vertical, self.k_vertical_alone,
         self.k_attitude, self.k_yaw, self.k_rotor) = kalman_gains(heli.drag_per_s, rotor_decay(heli), period_s,
                                                                   params, sensors.params)
        self._s = _Slots(len(_E), state)
        self._c = _Slots(len(_EC) + 3 * len(self.k_vertical), constants, "constants")
        self._model_constants = model_constants
        self._cmd = (ctypes.c_double * 5)()
        self._cmd_address = ctypes.addressof(self._cmd)
        c = self._c.view
        share, spread = gps_spread(params, sensors.params, period_s)
        s = sensors.params
        var_p, var_v = gps_variances(s)
        values = {"T": period_s, "LATENCY": latency, "NKV": len(self.k_vertical), "SHARE": share, "SPREAD": spread,
                  "KATT": self.k_attitude, "KROT": self.k_rotor, "ADAPTIVE": float(params.adaptive),
                  "VAR_P": var_p, "VAR_V": var_v,
                  "INNOV_W": innovation_weight(s, period_s), "CALM_BELOW": CALM_BELOW, "CALM_ABOVE": CALM_ABOVE}
        for i in range(3):
            values[f"KH{i}0"], values[f"KH{i}1"] = self.k_horizontal[i]
            values[f"KC{i}0"], values[f"KC{i}1"] = self.k_calm[i]
            values[f"KVA{i}"] = self.k_vertical_alone[i]
            for j in range(3):
                values[f"KVG{i}{j}"] = self.k_vertical_gps[i][j]
        for i in range(2):
            for j in range(2):
                values[f"KY{i}{j}"] = self.k_yaw[i][j]
        for name, value in values.items():
            c[_EC[name]] = value
        c[len(_EC):len(_EC) + 3 * len(self.k_vertical)] = [k for phase in self.k_vertical for k in phase]
        self._s.view[0:len(_E)] = [0.0] * len(_E)
        self._s.view[_E["INNOV"]] = CALM_ABOVE

    def attach(self, plant: CompiledHelicopterModel) -> None:
        if not isinstance(plant, CompiledHelicopterModel):
            raise TypeError("the compiled estimator measures a CompiledHelicopterModel")
        self.plant = plant
        m0 = _E["MODEL0"]
        self.model = model = CompiledHelicopterModel(plant.params, plant.period_s, inputs=tuple(plant.u_applied),
                                                     state=self._s.array[m0:m0 + len(_P)],
                                                     constants=self._model_constants)
        model.set_state(plant.state())
        self.plant_moved()
        v = self._s.view
        v[_E["D0"]] = v[_E["D1"]] = v[_E["D2"]] = 0.0
        v[_E["H_HEAD"]] = v[_E["H_LEN"]] = 0.0  # the history cleared; the steps since the GPS kept
        v[_E["PEND_LEFT"]] = 0.0
        v[_E["INNOV"]], v[_E["CALM"]] = CALM_ABOVE, 0.0


    def plant_moved(self) -> None:
        """Re-read the addresses of the plant measured (after :meth:`CompiledHelicopterModel.relocate`)."""
        sensors = self.sensors
        self._args = (self._s.address, self._c.address, self.model._c.address, sensors._s.address,
                      sensors._c.address, self.plant._s.address, self._cmd_address)

    @property
    def calm(self) -> bool:
        """Whether the horizontal filter flies its calm air gains (``EstimatorParams.adaptive``)."""
        return self._s.view[_E["CALM"]] != 0.0

    @property
    def disturbance(self) -> list[float]:
        """The disturbance acceleration (x, y, z; mm/s^2), a copy."""
        k = _E["D0"]
        return self._s.view[k:k + 3]

    def update(self, command) -> None:
        """Predict with ``command`` (the inputs just commanded), then correct with this step's readings."""
        _pack5(self._cmd, 0, *command)
        args = self._args
        left = self._update(*args)
        if left < sensors_layout.ROWS_PER_STEP:
            self.sensors._refill()
            if left < 0:
                self._update(*args)


# -- the wind ----------------------------------------------------------------------------------


class CompiledWindField:
    """model.wind.WindField in C: ``sample`` advances the turbulence, gusts blow from bounded slots.

    ``state`` / ``constants``: arrays of ``WIND_COUNT`` / ``WINDC_COUNT`` slots. ``add_gust``
    raises ValueError when wind_layout.GUSTS gusts are already waiting or blowing. Without
    ``state`` the field allocates its gust slots only once a gust is added and its block of
    turbulence deviates only once turbulence blows (the C reads each only then; the deviates
    are drawn from the generator in the same order whenever the block comes, so they are the
    same numbers): calm air holds the slots before ``WIND_G0``, and each growth calls
    :attr:`on_move`.
    """

    def __init__(self, params: WindParams, period_s: float, rng: np.random.Generator, *,
                 state: np.ndarray | None = None, constants: np.ndarray | None = None) -> None:
        lib = library()
        self._sample, self._add_gust = lib.hero_wind_sample, lib.hero_wind_add_gust
        self.period_s = period_s
        self._rng = rng
        self._s = _Slots(len(_W), state) if state is not None else _Slots(_W["G0"])
        self._block = None  # the deviates' rows, once the state holds them
        self.on_move = None
        """Called (no arguments) after the state grew its block of deviates: whoever holds its
        address re-reads it."""
        self._c = _Slots(len(_WC), constants, "constants")
        c = self._c.view
        for name, value in {"T": period_s, "KNOT_M_S": KNOT_M_S, "FT_M": FT_M, "MIN_AIRSPEED": MIN_AIRSPEED_M_S,
                            "HEIGHT_QUANTUM": HEIGHT_QUANTUM_M, "SQRT3": math.sqrt(3.0)}.items():
            c[_WC[name]] = value
        v = self._s.view
        v[0:len(v)] = [0.0] * len(v)  # ROW 0: no refill asked for while there is no block
        self._air = (ctypes.c_double * 3)()
        self._air_address = ctypes.addressof(self._air)
        if state is not None:
            self._grow()
        self.set(params)

    def relocate(self, constants: np.ndarray) -> None:
        """Read the constants from ``constants`` from now on (the values are copied; written only when
        the field is built, so fields of one period may share one array). Whoever passes the
        addresses to C (model.kernel.airframe) re-reads them."""
        self._c = self._c.moved(len(_WC), constants, "constants")

    def _hold(self, count: int) -> None:
        """Hold at least the first ``count`` slots (the state moves, its values kept, unless it has them)."""
        have = len(self._s.array)
        if have < count:
            self._s = self._s.moved(have, np.zeros(count))

    def _grow(self) -> None:
        """Hold the block of deviates from now on (the state moves unless it is the caller's), filled."""
        rows, n0 = wind_layout.NOISE_ROWS, _W["NOISE0"]
        self._hold(len(_W))
        self._block = self._s.array[n0:n0 + 3 * rows].reshape(rows, 3)
        self._s.array[_W["ROW"]] = rows  # every row used: the refill draws them all
        self._refill()

    def _refill(self) -> None:
        """Move the unused rows to the front and fill the rest from the generator (rows of 3, as model.wind);
        nothing while there is no block."""
        if self._block is None:
            return
        a = self._s.array
        row = int(a[_W["ROW"]])
        block, left = self._block, wind_layout.NOISE_ROWS - row
        block[:left] = block[row:]
        self._rng.standard_normal(out=block[left:])
        a[_W["ROW"]] = 0.0

    def set(self, params: WindParams) -> None:
        """Use ``params`` from now on (mean wind and turbulence; the filters keep their state)."""
        self.params = params
        v = self._s.view
        v[_W["SCALES_AT"]] = math.nan
        self.mean_mm_s = mx, my, _ = mean_wind_mm_s(params)
        v[_W["MEAN_X"]], v[_W["MEAN_Y"]] = mx, my
        speed = math.hypot(mx, my)
        v[_W["ALONG_X"]], v[_W["ALONG_Y"]] = (mx / speed, my / speed) if speed > 0 else (1.0, 0.0)
        v[_W["KIND"]] = wind_layout.KINDS[params.turbulence]
        v[_W["W20_KT"]] = TURBULENCE_W20_KT.get(params.turbulence, 0.0)
        v[_W["SIGMA"]], v[_W["LENGTH"]] = params.sigma_m_s, params.length_m
        if params.turbulence == "none":
            k = _W["U"]
            v[k:k + 8] = [0.0] * 8  # U, V1, V2, W1, W2 and the last turbulence sample
        elif self._block is None:
            self._grow()
            if self.on_move is not None:
                self.on_move()

    def add_gust(self, gust: Gust) -> None:
        """A (1 - cos) gust to blow at its start time (gusts that overlap add up)."""
        if len(self._s.array) < _W["NOISE0"]:  # the first gust: the slots for them
            self._hold(_W["NOISE0"])
            if self.on_move is not None:
                self.on_move()
        if self._add_gust(self._s.address, gust.start_s, gust.amplitude_m_s, gust.duration_s, gust.from_deg,
                          gust.up_m_s) != 0:
            raise ValueError(f"the compiled wind holds {wind_layout.GUSTS} gusts at once: this one is one too many")

    def clear(self) -> None:
        """Calm air: no mean wind, no turbulence, no gusts."""
        self._s.view[_W["N_GUSTS"]] = 0.0
        self.set(WindParams())

    @property
    def gusts(self) -> list[Gust]:
        """The gusts waiting or blowing, oldest first (rebuilt from the slots)."""
        v = self._s.view
        out = []
        for i in range(int(v[_W["N_GUSTS"]])):
            k = _W["G0"] + i * len(_G)
            g = v[k:k + len(_G)]
            out.append(Gust(start_s=g[_G["START"]], amplitude_m_s=g[_G["AMPLITUDE"]],
                            duration_s=g[_G["DURATION"]], from_deg=g[_G["FROM"]], up_m_s=g[_G["UP"]]))
        return out

    @property
    def turbulence_mm_s(self) -> tuple[float, float, float]:
        """The last turbulence sample (model frame, mm/s)."""
        k = _W["TURB_X"]
        return tuple(self._s.view[k:k + 3])

    @property
    def quiet(self) -> bool:
        return not (self.params.speed_m_s or self.params.turbulence != "none" or self._s.view[_W["N_GUSTS"]])

    def sample(self, time_s: float, z_mm: float, vx_mm_s: float, vy_mm_s: float) -> tuple[float, float, float]:
        """The air velocity (x, y, z; mm/s) at a vehicle at height ``z_mm`` moving at (vx, vy)."""
        args = (self._s.address, self._c.address, time_s, z_mm, vx_mm_s, vy_mm_s, self._air_address)
        left = self._sample(*args)
        if left < 1:
            self._refill()
            if left < 0:
                self._sample(*args)
        return _unpack3(self._air, 0)
