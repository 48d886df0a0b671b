"""The MARVIN airframe flown by the compiled kernel: one C call a step, and groups of them.

:class:`CompiledMarvinAirframe` is :class:`model.marvin.MarvinAirframe` whose
parts are the compiled twins (:mod:`model.kernel.physics`,
:mod:`model.kernel.guidance`) and whose :meth:`~CompiledMarvinAirframe.step`
is ``hero_airframe_step`` (``airframe.c``): the air, the guidance, the law,
the plant and the estimator of one step in one call, the same numbers as the
Python airframe bit for bit (tests/test_kernel_airframe.py). Orders, readings
and retuning go through the parts' wrappers, as in the Python airframe.

:class:`CompiledGroup` steps many of them together for
:class:`sitl.runtime.batch.BatchRun` (``hero_group_fly``), with the same
interface as :class:`sitl.runtime.batch.SteppedGroup`.

What the kernel does not hold (a tabulated or re-linearised kappa, a GPS
latency beyond its queues, a Python wind field) raises
:class:`~model.kernel.build.KernelUnavailable` when the airframe is built; the
caller (:func:`sitl.runtime.simulation.build_vehicle`) then builds the Python one.
"""

from __future__ import annotations

import ctypes
import math
import struct

import numpy as np

from model.kernel import (airframe_layout, estimator_layout, guidance_layout, law_layout, plant_layout, record_layout,
                          sensors_layout, wind_layout)
from model.kernel.build import KernelUnavailable, load_library
from model.kernel.guidance import DEFAULT_MAX_AHEAD, CompiledGuidance, state_size
from model.kernel.physics import (CompiledHelicopterModel, CompiledKalmanEstimator, CompiledLqrController,
                                  CompiledWindField)
from model.marvin import MarvinAirframe
from model.estimator import TruthEstimator

__all__ = ["CompiledMarvinAirframe", "CompiledGroup", "REFILL_SENSORS", "REFILL_WIND"]

_AF, _AW = airframe_layout.STATE, airframe_layout.WATCH
_vp, _l = ctypes.c_void_p, ctypes.c_long
_unpack5 = struct.Struct("5d").unpack_from
_unpack3 = struct.Struct("3d").unpack_from
_unpack11 = struct.Struct("11d").unpack_from
_REF_AT = 8 * guidance_layout.GD["REF0"]
_AW_COUNT = len(airframe_layout.WATCH)
if tuple(airframe_layout.WATCH) != ("AT_STEP", "ARRIVED", "GROUND", "CRASH", "CRASH_SPEED", "CRASH_TILT", "SETTLE"):
    raise ImportError("airframe_layout.WATCH changed: update set_watch's packing order")
_pack_watch = struct.Struct("7d").pack_into  # a lane's AW row, in that order
_REC_WIDTH = len(record_layout.ROW)
if record_layout.VEHICLE != ("QUEUED", "CAPACITY", "MAY_SEND", "HOVER", "FLYING", "ARMED", "HEALTH", "FAILSAFE"):
    raise ImportError("record_layout.VEHICLE changed: update airframe.c record_row's RS_VEH0..7 order")
_RS = airframe_layout.RECORDER


class _Addresses(ctypes.Structure):
    """``hero_airframe`` of airframe.c: the addresses of one airframe's arrays."""

    _fields_ = [(name, _vp) for name in ("af", "plant", "plant_c", "law", "law_c", "guid", "guid_s", "est", "est_c",
                                          "model_c", "sens", "sens_c", "wind", "wind_c")] + [
        ("sens_rows", _l), ("wind_rows", _l), ("rec", _vp), ("rec_rows", _l), ("rec_state", _vp)]


def _library() -> ctypes.CDLL:
    lib = load_library()
    lib.hero_airframe_step.restype, lib.hero_airframe_step.argtypes = ctypes.c_int, [_vp]
    lib.hero_group_fly.restype = None
    lib.hero_group_fly.argtypes = [_l, _vp, _vp, _vp, _vp, _l, _vp, _vp, _vp, _vp]
    return lib


_LINE_DOUBLES = 8
"""Doubles in a 64-byte cache line: a group's arena starts on one."""


def _aligned(count: int) -> np.ndarray:
    """``count`` zeroed float64 starting on a cache line."""
    raw = np.zeros(count + _LINE_DOUBLES)
    skip = (-raw.ctypes.data % (8 * _LINE_DOUBLES)) // 8
    return raw[skip:skip + count]


REFILL_SENSORS, REFILL_WIND = 1, 2
"""hero_airframe_step's bits: the noise block to refill before the next step."""


class CompiledMarvinAirframe(MarvinAirframe):
    """MarvinAirframe in C (the same constructor; ``navigation`` a TruthEstimator or a
    CompiledKalmanEstimator; :meth:`fly_in` takes a CompiledWindField)."""

    compiled = True
    _plant_class = CompiledHelicopterModel
    _controller_class = CompiledLqrController

    def _guidance(self, params, envelope, period_s, heli):
        return CompiledGuidance(params, envelope, period_s, heli, max_ahead=self._max_ahead)

    def __init__(self, heli, control, guidance, period_s, *, max_ahead: int = DEFAULT_MAX_AHEAD, **kwargs) -> None:
        if control.kappa != "exact":
            raise KernelUnavailable(f"the compiled law flies the exact kappa, not {control.kappa!r}")
        navigation = kwargs.get("navigation")
        if navigation is not None and not isinstance(navigation, (TruthEstimator, CompiledKalmanEstimator)):
            raise KernelUnavailable(f"the compiled airframe flies on the truth or the compiled Kalman filter, "
                                    f"not {type(navigation).__name__}")
        self._lib = _library()
        self._max_ahead = max_ahead
        self._af = np.zeros(len(_AF))
        self._view = (ctypes.c_double * len(_AF)).from_address(self._af.ctypes.data)
        self._addresses = _Addresses()
        self._address = ctypes.addressof(self._addresses)
        super().__init__(heli, control, guidance, period_s, **kwargs)
        self._rec_state: np.ndarray | None = None  # a recorder's RS_* state, once one attaches
        self.plant.on_move = self.guidance.on_move = self._wire  # a retune's own copy of the constants
        self._wire()

    def hot_size(self, ring_pieces: int | None = None) -> int:
        """Doubles of the state :meth:`relocate` packs (``ring_pieces``: the guidance ring's, default its own)."""
        pieces = self.guidance.capacity if ring_pieces is None else ring_pieces
        return len(_AF) + len(plant_layout.STATE) + len(law_layout.STATE) + state_size(pieces)

    def relocate(self, row: np.ndarray, shared: dict, ring_pieces: int | None = None,
                 addresses: _Addresses | None = None) -> None:
        """Keep this airframe's per-step state in ``row`` (a float64 view of :meth:`hot_size` doubles,
        e.g. one row of a group's arena): its own slots, the plant's, the law's and the guidance's
        with its rings (``ring_pieces`` of them from now on; default the present capacity), in that
        order, the values copied. The constants go to ``shared`` (a dict the caller keeps for many
        airframes: equal constants, one array), the wind's too. The Kalman filter, the sensors and
        the wind's state stay where they are, and so does the law a retune designs later. ``addresses``: where the C's
        hero_airframe of this airframe is kept from now on (an element of a group's array, so a
        group reads them in a row). Raises GuidanceCapacityError (nothing moved) when the path in
        force does not fit ``ring_pieces``."""
        n_af, n_p, n_l = len(_AF), len(plant_layout.STATE), len(law_layout.STATE)
        guidance_at = n_af + n_p + n_l
        self.guidance.relocate(row[guidance_at:guidance_at + state_size(
            self.guidance.capacity if ring_pieces is None else ring_pieces)],
            _share(shared, "guidance", self.guidance._settings), capacity=ring_pieces, shared=True)
        row[:n_af] = self._af
        self._af = row[:n_af]
        self._view = (ctypes.c_double * n_af).from_address(self._af.ctypes.data)
        self.plant.relocate(row[n_af:n_af + n_p], _share(shared, "plant", self.plant._c.array), shared=True)
        self.controller.relocate(row[n_af + n_p:guidance_at], _share(shared, "law", self.controller._c.array))
        if self.wind is not None:
            self.wind.relocate(_share(shared, "wind", self.wind._c.array))
        if isinstance(self.navigation, CompiledKalmanEstimator):
            self.navigation.plant_moved()
        if addresses is not None:
            ctypes.pointer(addresses)[0] = self._addresses
            self._addresses, self._address = addresses, ctypes.addressof(addresses)
        self._wire()

    def _estimate(self):
        address = getattr(self, "_estimate_address", None)  # (None while MarvinAirframe.__init__ runs)
        return address if address is not None else self.navigation.state()  # read where it lives

    def _wire(self) -> None:
        """Point hero_airframe at the parts' arrays (again after a part was replaced)."""
        a = self._addresses
        a.af = self._af.ctypes.data
        a.plant, a.plant_c = self.plant._s.address, self.plant._c.address
        a.law, a.law_c = self.controller._s.address, self.controller._c.address
        a.guid, a.guid_s = self.guidance.state.ctypes.data, self.guidance._settings.ctypes.data
        nav = self.navigation
        if isinstance(nav, CompiledKalmanEstimator):
            a.est, a.est_c, a.model_c = nav._s.address, nav._c.address, nav.model._c.address
            a.sens, a.sens_c = nav.sensors._s.address, nav.sensors._c.address
            a.sens_rows = sensors_layout.NOISE_ROWS
        else:
            a.est = a.est_c = a.model_c = a.sens = a.sens_c = None
        self._estimate_address = ctypes.c_void_p(
            a.est + 8 * estimator_layout.STATE["MODEL0"] if a.est else a.plant + 8 * plant_layout.STATE["X"])
        wind = self.wind
        if wind is not None:
            a.wind, a.wind_c, a.wind_rows = wind._s.address, wind._c.address, wind_layout.NOISE_ROWS
        else:
            a.wind = a.wind_c = None

    # -- the air ----------------------------------------------------------------------
    def fly_in(self, wind) -> None:
        if wind is not None and not isinstance(wind, CompiledWindField):
            raise TypeError(f"the compiled airframe flies in a CompiledWindField, not {type(wind).__name__}")
        self.wind = wind
        if wind is not None:
            wind.on_move = self._wire  # turbulence grows its block of deviates
        if hasattr(self, "_addresses") and self._addresses.af:
            self._wire()

    @property
    def air_mm_s(self) -> tuple[float, float, float]:
        return _unpack3(self._view, 8 * _AF["AIR_X"])

    @air_mm_s.setter
    def air_mm_s(self, value) -> None:  # MarvinAirframe.__init__ says "still air"
        self._view[_AF["AIR_X"]:_AF["AIR_X"] + 3] = list(value)

    # -- one step -----------------------------------------------------------------------
    def step(self) -> None:
        need = self._lib.hero_airframe_step(self._address)
        if need:
            self.refill(need)

    def refill(self, need: int = REFILL_SENSORS | REFILL_WIND) -> None:
        """Refill the noise blocks hero_airframe_step asked for (its REFILL_* bits; default: every
        block this airframe has). A block refilled early keeps its unused rows first and draws
        only what was used, so the deviates are the same numbers whenever it is refilled."""
        if need & REFILL_SENSORS and isinstance(self.navigation, CompiledKalmanEstimator):
            self.navigation.sensors._refill()
        if need & REFILL_WIND and self.wind is not None:
            self.wind._refill()

    @property
    def _steps(self) -> int:
        return int(self._view[_AF["STEPS"]])

    @_steps.setter
    def _steps(self, value: int) -> None:
        self._view[_AF["STEPS"]] = value

    @property
    def saturated(self) -> bool:
        return self._view[_AF["SATURATED"]] != 0.0

    @saturated.setter
    def saturated(self, value: bool) -> None:
        self._view[_AF["SATURATED"]] = 1.0 if value else 0.0

    def inputs(self) -> tuple[float, ...]:
        return tuple(self.controller.command)

    def reference(self) -> tuple[float, ...]:
        return _unpack11(self.guidance.state, _REF_AT)

    def retune(self, guidance, servo_alpha=None, envelope=None) -> None:
        super().retune(guidance, servo_alpha, envelope)
        self._wire()  # a new lag is a new controller

    # -- a recorder's buffer ------------------------------------------------------------
    def record_into(self, rows: np.ndarray | None, written: int = 0) -> None:
        """From the next step on, each step writes its :data:`model.kernel.record_layout.ROW` row
        into ``rows`` (float64, C-contiguous, (n, REC_COUNT); the caller keeps it alive) after
        the ``written`` rows already there, while it has room; None: no more rows."""
        a = self._addresses
        if rows is None:
            a.rec, a.rec_rows = None, 0
            return
        if rows.dtype != np.float64 or rows.ndim != 2 or rows.shape[1] != _REC_WIDTH or not rows.flags.c_contiguous:
            raise ValueError(f"a record buffer is a C-contiguous float64 (n, {_REC_WIDTH}) array")
        self._recorder_state()[_RS["ROWS"]] = written
        a.rec, a.rec_rows = rows.ctypes.data, rows.shape[0]

    @property
    def recording(self) -> bool:
        """A buffer given to :meth:`record_into` is being written."""
        return bool(self._addresses.rec)

    def recorded_rows(self) -> int:
        """The rows of the buffer given to :meth:`record_into` written so far."""
        return 0 if self._rec_state is None else int(self._rec_state[_RS["ROWS"]])

    def set_vehicle_row(self, values) -> None:
        """The vehicle's part of the rows written from the next step on (record_layout.VEHICLE order)."""
        self._recorder_state()[_RS["VEH0"]:_RS["VEH0"] + len(record_layout.VEHICLE)] = values

    def _recorder_state(self) -> np.ndarray:
        """The RS_* array (made on first use: only a recorded airframe has one), wired to the C."""
        if self._rec_state is None:
            self._rec_state = np.zeros(len(_RS))
            self._addresses.rec_state = self._rec_state.ctypes.data
        return self._rec_state


def _share(shared: dict, kind: str, values: np.ndarray) -> np.ndarray:
    """The array of ``shared`` holding ``values`` of ``kind`` (made on first sight: equal values, one array)."""
    key = (kind, values.tobytes())
    array = shared.get(key)
    if array is None:
        array = shared[key] = values.copy()
    return array


class CompiledGroup:
    """:class:`sitl.runtime.batch.SteppedGroup` for compiled airframes: ``hero_group_fly`` steps them.

    The group keeps the airframes' per-step state in one arena, a row per airframe
    (:meth:`CompiledMarvinAirframe.relocate`: its own slots, plant, law and guidance, contiguous;
    the rows one after the other from a cache line on), and their constants once per design
    (equal constants, one array; a retune gives a vehicle its own copy). ``hero_group_fly`` flies
    them lane after lane, each until its next event, so a vehicle's row and the constants stay in
    the cache while it flies. ``ring_pieces``: the guidances' ring capacity in the arena (default:
    each its own); an order needing more raises GuidanceCapacityError. ``log_steps``: the flight
    log's rows kept per airframe (0: none). :attr:`row_bytes` is a row's size and
    :attr:`shared_bytes` the constants' size. An airframe lives in the last group made of it.
    """

    def __init__(self, airframes, log_steps: int, ring_pieces: int | None = None) -> None:
        n = len(airframes)
        self._lib = _library()
        self.airframes = list(airframes)
        row = max(af.hot_size(ring_pieces) for af in self.airframes)  # (unpadded: measured no slower)
        self._arena = _aligned(n * row).reshape(n, row)
        self._shared: dict = {}
        self._structs = (_Addresses * n)()
        for k, af in enumerate(self.airframes):
            af.relocate(self._arena[k], self._shared, ring_pieces, self._structs[k])
        self.row_bytes = 8 * row
        self.shared_bytes = sum(a.nbytes for a in self._shared.values())
        self.logs = np.zeros((n, max(0, log_steps), len(airframe_layout.LOG)))
        self._log_steps = self.logs.shape[1]
        self._watch = np.zeros((n, len(_AW)))
        self._watch[:, _AW["AT_STEP"]] = math.inf
        self._watch_view = (ctypes.c_double * self._watch.size).from_address(self._watch.ctypes.data)
        self._pointers = (ctypes.c_void_p * n)(*[af._address for af in airframes])
        self._flagged = np.zeros(n, dtype=np.int64)
        self._refill = np.zeros(n, dtype=np.int64)
        self._counts = np.zeros(2, dtype=np.int64)
        self._lanes = np.zeros(n, dtype=np.int64)
        c = self._counts.ctypes.data
        self._count_view = (ctypes.c_long * 2).from_address(c)
        self._lanes_given = None
        self._args = (self._lanes.ctypes.data, ctypes.addressof(self._pointers), self._watch.ctypes.data,
                      self.logs.ctypes.data, self._log_steps, self._flagged.ctypes.data, c,
                      self._refill.ctypes.data, c + 8)  # hero_group_fly's arguments after n, made once

    def state_bytes(self) -> tuple[int, int, int]:
        """(bytes in the arena, bytes outside it, of the first airframe; constant bytes of the whole
        group) of the kernel's arrays: the airframe's arena row with its watch and log rows; the wind
        field's state, the filter's and sensors' (noise blocks included) and a recorder's slots; the
        constants the group shares (the wind's among them) plus the filter's and sensors', each
        vehicle's own."""
        af = self.airframes[0]
        arena = self.row_bytes + self._watch[0].nbytes + self.logs[0].nbytes
        outside, const, n = 0, self.shared_bytes, len(self.airframes)
        nav = af.navigation
        if isinstance(nav, CompiledKalmanEstimator):
            outside += nav._s.array.nbytes + nav.sensors._s.array.nbytes
            const += (nav._c.array.nbytes + nav.sensors._c.array.nbytes + nav.model._c.array.nbytes) * n
        if af.wind is not None:
            outside += af.wind._s.array.nbytes
        if af._rec_state is not None:
            outside += af._rec_state.nbytes
        return arena, outside, const

    def fly_steps(self, lanes: np.ndarray, steps: int) -> None:
        """Step each of ``lanes`` ``steps`` times and run no logic (a benchmark's and a test's loop):
        their watches are set to stop them there and for nothing else (what :meth:`set_watch` set is
        lost); a noise block that runs low is refilled on the way, as :meth:`fly` does."""
        lanes = np.asarray(lanes, dtype=np.int64)
        self._watch[lanes] = 0.0
        self._watch[lanes, _AW["AT_STEP"]] = [self.step_count(i) + steps for i in lanes.tolist()]
        while lanes.size:
            lanes = lanes[~np.isin(lanes, self.fly(lanes))]

    def step_count(self, i: int) -> int:
        """The steps airframe ``i`` has flown."""
        return int(self.airframes[i]._view[_AF["STEPS"]])

    def set_watch(self, i: int, watch, at_step: float, settle_mm: float = 0.0) -> None:
        arrived, ground, crash, at, speed, tilt = watch
        _pack_watch(self._watch_view, 8 * _AW_COUNT * i, min(at, at_step), arrived, ground, crash, speed, tilt,
                    settle_mm)

    def fly(self, lanes: np.ndarray) -> list[int]:
        if lanes is not self._lanes_given:  # (BatchRun hands the same array until a lane stops)
            self._lanes[:len(lanes)] = lanes
            self._lanes_given = lanes
        n = len(lanes)
        counts, fly, args = self._count_view, self._lib.hero_group_fly, self._args
        while True:
            fly(n, *args)
            if counts[1]:
                airframes = self.airframes
                for i in self._refill[:counts[1]].tolist():
                    airframes[i].refill()
            if counts[0]:
                return self._flagged[:counts[0]].tolist()
