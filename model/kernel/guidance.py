"""The two-phase guidance flown by the compiled kernel: a drop-in for :class:`model.guidance.TwoPhaseGuidance`.

:class:`CompiledGuidance` takes the same constructor arguments, has the same
public attributes and methods, and returns the same values bit for bit
(``guidance.c`` is a line-by-line port; ``tests/test_kernel_guidance.py``
flies both). Its whole state is one float64 array (:mod:`model.kernel.guidance_layout`)
-- its own, or a caller's slice, so a batch owns one N x size array -- and
its settings a second one, rewritten when ``params`` or ``envelope`` is
assigned. :class:`~model.kernel.build.KernelUnavailable` from the constructor
means the kernel cannot be built here: use the Python class.

Sizing: the path is a ring of pieces. An order adds at most one piece for the
goto's own leg and two (an arc and a line) per new waypoint ahead, and the
path keeps the legs not yet flown; :func:`piece_capacity` sizes the ring for
chains of up to ``max_ahead`` waypoints ahead: ``4 * (max_ahead + 1) + 2``
pieces (a whole chain not yet flown when the next order's whole chain
arrives, plus a stop; the 5 m/s figure-eight fed through the vehicle's
16-waypoint buffer holds 63 of the 70 this gives for 16). The plan's ring
has one vertex more than the path's pieces; :func:`state_size` is
``GD_COUNT + 16 * capacity + 5 * (capacity + 1)`` doubles. An order that
would not fit changes nothing and raises :class:`GuidanceCapacityError`.
"""

from __future__ import annotations

import ctypes
from itertools import chain
import math
import struct

import numpy as np

from model import guidance as _py
from model.kernel.build import load_library
from model.kernel.guidance_layout import GD, GDP, GDV, GS, MODES
from model.params import EnvelopeParams, GuidanceParams, HelicopterParams
from model.units import W360

__all__ = ["CompiledGuidance", "GuidanceCapacityError", "piece_capacity", "state_size", "write_settings",
           "DEFAULT_MAX_AHEAD"]

DEFAULT_MAX_AHEAD = 16
"""Longest chain of waypoints ahead sized for by default: the vehicle's default buffer (16 waypoints)."""

_MODE_NAMES = tuple(getattr(_py, name) for name in MODES)  # code k -> model.guidance's mode string
GS_COUNT = len(GS)
_STATE = struct.Struct("11d")  # the vehicle's state x in, and the reference x^h out
_FEEDFORWARD = struct.Struct("5d")
_REF_AT, _FF_AT = 8 * GD["REF0"], 8 * GD["FF0"]  # byte offsets in the state
_MODE, _PHASE, _ARRIVED, _SPEED, _ACCEPTANCE = (GD[k] for k in ("MODE", "PHASE", "ARRIVED", "SPEED", "ACCEPTANCE"))
_TARGET = GD["TARGET_X"]
_RX, _RY, _RVX, _RVY = (GD[k] for k in ("RX", "RY", "RVX", "RVY"))
_P = ctypes.c_void_p
_D = ctypes.c_double
_I = ctypes.c_int


class GuidanceCapacityError(RuntimeError):
    """An order would need more path pieces than the guidance's ring holds (nothing was changed)."""


def piece_capacity(max_ahead: int) -> int:
    """Pieces of path ring that chains of up to ``max_ahead`` waypoints ahead need (module docstring)."""
    if max_ahead < 0:
        raise ValueError(f"max_ahead must be >= 0, got {max_ahead!r}")
    return 4 * (max_ahead + 1) + 2


def _library() -> ctypes.CDLL:
    lib = load_library()
    if not getattr(lib, "_guidance_typed", False):
        lib.hero_guidance_size.argtypes = [_I]
        lib.hero_guidance_size.restype = _I
        lib.hero_guidance_init.argtypes = [_P, _P, _I]
        lib.hero_guidance_init.restype = _I
        lib.hero_guidance_idle.argtypes = [_P]
        lib.hero_guidance_idle.restype = None
        lib.hero_guidance_hold.argtypes = [_P, _P, _P]
        lib.hero_guidance_hold.restype = None
        lib.hero_guidance_vertical.argtypes = [_P, _P, _P, _D]
        lib.hero_guidance_vertical.restype = None
        lib.hero_guidance_goto.argtypes = [_P, _P, _P, _D, _D, _D, _D, _D, _I, _P]
        lib.hero_guidance_goto.restype = _I
        lib.hero_guidance_set_ahead.argtypes = [_P, _P, _I, _P]
        lib.hero_guidance_set_ahead.restype = _I
        lib.hero_guidance_reference.argtypes = [_P, _P, _P]
        lib.hero_guidance_reference.restype = None
        lib._guidance_typed = True
    return lib


def state_size(capacity: int) -> int:
    """Doubles in the state of one guidance whose path ring holds ``capacity`` pieces."""
    return _library().hero_guidance_size(capacity)


def write_settings(out: np.ndarray, params: GuidanceParams, envelope: EnvelopeParams, period_s: float,
                   heli: HelicopterParams) -> np.ndarray:
    """Fill the ``GS`` settings array ``out`` (GS_COUNT doubles) as TwoPhaseGuidance derives them; returns it."""
    _write_params(out, params)
    _write_envelope(out, envelope)
    s = GS
    out[s["PERIOD"]] = period_s
    out[s["HOVER_RPM"]] = heli.E6
    out[s["U_HOVER0"]:s["U_HOVER0"] + 5] = heli.hover_inputs
    out[s["U_IDLE0"]:s["U_IDLE0"] + 5] = heli.idle_inputs  # (the airframe's command while idle)
    out[s["ATT_PER_ACCEL"]] = W360 / (2 * math.pi * heli.gravity)
    out[s["DRAG_PER_S"]] = heli.drag_per_s
    out[s["CYCLIC_PER_RATE_X"]] = heli.E5x / heli.E4x
    out[s["CYCLIC_PER_RATE_Y"]] = heli.E5y / heli.E4y
    out[s["SMOOTH_WEIGHT"]] = period_s / (_py.REFERENCE_TAU_S + period_s)
    out[s["CORNER_LIFT"]] = _py.corner_lift_s2(period_s)
    out[s["STOP_TAU"]] = _py.STOP_TAU_S
    out[s["BRAKE_FRACTION"]] = _py.BRAKE_FRACTION
    out[s["SNAP"]] = _py.SNAP_MM
    out[s["ARC_LEG_FRACTION"]] = _py.ARC_LEG_FRACTION
    out[s["Z_LEAD"]] = _py.Z_LEAD_MM
    out[s["YAW_LEAD"]] = _py.YAW_LEAD_STEPS
    out[s["W360"]] = W360
    return out


def _write_params(out: np.ndarray, p: GuidanceParams) -> None:
    out[GS["TOLERANCE_XY"]] = p.tolerance_xy_mm
    out[GS["TOLERANCE_Z"]] = p.tolerance_z_mm
    out[GS["HEADING_TOLERANCE"]] = p.heading_tolerance_steps
    out[GS["CORNER_DEVIATION"]] = p.corner_deviation_mm
    out[GS["MAX_LEAD"]] = p.max_lead_mm


def _write_envelope(out: np.ndarray, e: EnvelopeParams) -> None:
    out[GS["CRUISE_SPEED"]] = e.cruise_speed_mm_s
    out[GS["ACCEL"]] = e.accel_mm_s2
    out[GS["LATERAL_ACCEL"]] = e.lateral_accel_mm_s2
    out[GS["JERK"]] = e.jerk_mm_s3
    out[GS["CLIMB_RATE"]] = e.climb_rate_mm_s
    out[GS["DESCENT_RATE"]] = e.descent_rate_mm_s
    out[GS["VERTICAL_ACCEL"]] = e.vertical_accel_mm_s2
    out[GS["YAW_RATE"]] = e.yaw_rate_steps_s
    out[GS["YAW_ACCEL"]] = e.yaw_accel_steps_s2
    out[GS["YAW_JERK"]] = e.yaw_accel_steps_s2 / _py.JERK_RISE_S


_NAN = math.nan


def _heading(value) -> float:
    return math.nan if value is None else float(value)


class CompiledGuidance:
    """:class:`model.guidance.TwoPhaseGuidance` in C (same arguments, attributes, methods and values).

    ``max_ahead``: the longest chain of waypoints ahead the ring is sized for
    (:func:`piece_capacity`). ``state``: a caller's contiguous float64 array
    of at least :func:`state_size` doubles to keep the state in (e.g. a row
    of a batch's N x size array); by default the guidance allocates its own.
    """

    def __init__(self, params: GuidanceParams, envelope: EnvelopeParams, period_s: float,
                 heli: HelicopterParams, *, max_ahead: int = DEFAULT_MAX_AHEAD,
                 state: np.ndarray | None = None) -> None:
        lib = _library()
        capacity = piece_capacity(max_ahead)
        size = lib.hero_guidance_size(capacity)
        if state is None:
            state = np.zeros(size)
        elif (state.dtype != np.float64 or state.ndim != 1 or not state.flags.c_contiguous
              or not state.flags.writeable or state.size < size):
            raise ValueError(f"state must be a writable contiguous float64 vector of at least {size} values")
        self._settings = np.zeros(GS_COUNT)
        write_settings(self._settings, params, envelope, period_s, heli)
        self._params, self._envelope = params, envelope
        self.period_s = period_s
        self.hover_rpm = heli.E6
        self.u_hover = heli.hover_inputs
        self.max_ahead = max_ahead
        self.capacity = capacity
        """Pieces the path's ring holds (:func:`piece_capacity` of ``max_ahead``, or what :meth:`relocate` gave)."""
        self._shared_settings = False
        self.on_move = None
        """Called (no arguments) after a settings change gave shared settings up for a copy of its own."""
        self._bind(state, self._settings)
        self._x = (_D * 11)()
        self._xp = ctypes.c_void_p(ctypes.addressof(self._x))
        self._ahead_buf = (_D * (4 * capacity))()
        self._packed: list = []  # the vertices whose doubles _ahead_buf holds, in order
        self._lib = lib
        self._reference = lib.hero_guidance_reference
        lib.hero_guidance_init(self._gp, self._sp, capacity)

    def _bind(self, state: np.ndarray, settings: np.ndarray) -> None:
        self.state, self._settings = state, settings
        self._g = memoryview(state)  # element access as Python floats, without numpy scalars
        # ctypes pointer objects made once: passing them costs a third of converting ints per call
        self._gp = ctypes.c_void_p(state.ctypes.data)
        self._sp = ctypes.c_void_p(settings.ctypes.data)

    def relocate(self, state: np.ndarray | None = None, settings: np.ndarray | None = None, *,
                 capacity: int | None = None, shared: bool = False) -> None:
        """Live in ``state`` (at least :func:`state_size` of ``capacity`` doubles; ``capacity``: the
        ring's pieces from now on, default the present ones) and read ``settings`` (GS_COUNT doubles)
        from now on; the values are copied, the rings' entries repacked from their first slot.
        ``shared``: other guidances of the same settings read the same array, so assigning
        :attr:`params` or :attr:`envelope` first gives this one a copy of its own (and calls
        :attr:`on_move`). Raises :class:`GuidanceCapacityError` (nothing changed) when the path
        in force does not fit ``capacity``. Whoever passes the addresses to C re-reads them."""
        old = self.state
        capacity = self.capacity if capacity is None else capacity
        pieces, vertices = int(old[GD["PIECE_LEN"]]), int(old[GD["PLAN_LEN"]])
        if pieces > capacity or vertices > capacity + 1 or capacity < 1:
            raise GuidanceCapacityError(f"the guidance path holds {pieces} pieces and {vertices} vertices: a ring "
                                        f"of {capacity} pieces cannot take them")
        if state is None:
            state = old if capacity == self.capacity else np.zeros(state_size(capacity))
        size = state_size(capacity)
        if (state.dtype != np.float64 or state.ndim != 1 or not state.flags.c_contiguous
                or not state.flags.writeable or state.size < size):
            raise ValueError(f"state must be a writable contiguous float64 vector of at least {size} values")
        if state is not old:
            n, p, v, cap = len(GD), len(GDP), len(GDV), self.capacity
            rings = old.copy()
            state[:size] = 0.0
            state[:n] = rings[:n]
            plan0 = n + capacity * p
            for k in range(pieces):
                at = n + (int(rings[GD["PIECE_HEAD"]]) + k) % cap * p
                state[n + k * p:n + (k + 1) * p] = rings[at:at + p]
            for k in range(vertices):
                at = n + cap * p + (int(rings[GD["PLAN_HEAD"]]) + k) % (cap + 1) * v
                state[plan0 + k * v:plan0 + (k + 1) * v] = rings[at:at + v]
            state[GD["PIECE_CAP"]], state[GD["PLAN_CAP"]] = capacity, capacity + 1
            state[GD["PIECE_HEAD"]] = state[GD["PLAN_HEAD"]] = 0.0
        if settings is not None:
            settings[:GS_COUNT] = self._settings[:GS_COUNT]
            self._shared_settings = shared
        self.capacity = capacity
        self._bind(state, self._settings if settings is None else settings)

    def _own_settings(self) -> None:
        """Before a settings change: shared settings are replaced by a copy of this guidance's own."""
        if self._shared_settings:
            self.relocate(settings=np.zeros(GS_COUNT))
            if self.on_move is not None:
                self.on_move()

    # -- settings ---------------------------------------------------------------
    @property
    def params(self) -> GuidanceParams:
        return self._params

    @params.setter
    def params(self, value: GuidanceParams) -> None:
        self._own_settings()
        _write_params(self._settings, value)
        self._params = value

    @property
    def envelope(self) -> EnvelopeParams:
        return self._envelope

    @envelope.setter
    def envelope(self, value: EnvelopeParams) -> None:
        self._own_settings()
        _write_envelope(self._settings, value)
        self._envelope = value

    # -- the public state -------------------------------------------------------
    @property
    def mode(self) -> str:
        return _MODE_NAMES[int(self._g[_MODE])]

    @property
    def phase(self) -> int:
        return int(self._g[_PHASE])

    @property
    def arrived(self) -> bool:
        return self._g[_ARRIVED] != 0.0

    @property
    def speed_mm_s(self) -> float:
        return self._g[_SPEED]

    @speed_mm_s.setter
    def speed_mm_s(self, value: float) -> None:
        self._g[_SPEED] = value

    @property
    def target(self) -> tuple:
        return tuple(self._g[_TARGET:_TARGET + 4].tolist())

    @property
    def acceptance_mm(self) -> float | None:
        value = self._g[_ACCEPTANCE]
        return None if math.isnan(value) else value

    @property
    def feedforward(self) -> list[float]:
        return list(_FEEDFORWARD.unpack_from(self.state, _FF_AT))

    @property
    def rx(self) -> float:
        return self._g[_RX]

    @property
    def ry(self) -> float:
        return self._g[_RY]

    @property
    def rvx(self) -> float:
        return self._g[_RVX]

    @property
    def rvy(self) -> float:
        return self._g[_RVY]

    # -- orders -----------------------------------------------------------------
    def _state(self, state) -> ctypes.c_void_p:
        """``state`` (11 values, or the address of 11 doubles in a ctypes.c_void_p) as C takes it."""
        if isinstance(state, ctypes.c_void_p):
            return state
        _STATE.pack_into(self._x, 0, *state)
        return self._xp

    def _check(self, need: int) -> None:
        if need:
            raise GuidanceCapacityError(
                f"the guidance path would need {need} pieces, its ring holds {self.capacity} "
                f"(sized for max_ahead={self.max_ahead}; see model.kernel.guidance.piece_capacity)")

    def _ahead(self, ahead) -> tuple[int, ctypes.Array]:
        """The waypoints ahead as 4 doubles each (heading None: NaN), in a buffer kept between calls.

        A vehicle hands the same chain again and again, one waypoint longer (a push) or one
        shorter at its head (flowing on): entries that are the very objects packed last time
        are kept (shifted when the head went), only the others are packed.
        """
        n = len(ahead)
        if 4 * n > len(self._ahead_buf):
            self._ahead_buf = (_D * (4 * n))()
            self._packed = []
        buf, packed = self._ahead_buf, self._packed
        if packed and n and ahead[0] is not packed[0] and len(packed) > 1 and ahead[0] is packed[1]:
            ctypes.memmove(buf, ctypes.addressof(buf) + 32, 32 * (len(packed) - 1))  # the head was flown on
            packed = packed[1:]
        kept, most = 0, min(n, len(packed))
        while kept < most and ahead[kept] is packed[kept]:
            kept += 1
        if kept < n:
            flat = [_NAN if v is None else v for v in chain.from_iterable(ahead[kept:])]  # (only a heading is None)
            struct.pack_into(f"{len(flat)}d", buf, 32 * kept, *flat)
        self._packed = list(ahead)
        return n, buf

    def idle(self) -> None:
        self._lib.hero_guidance_idle(self._gp)

    def hold(self, state) -> None:
        """Come to a smooth stop and hover there (see TwoPhaseGuidance.hold)."""
        self._lib.hero_guidance_hold(self._gp, self._sp, self._state(state))

    def vertical(self, state, z_mm: float) -> None:
        """Climb or descend to ``z_mm`` over the point where the horizontal reference stops."""
        self._lib.hero_guidance_vertical(self._gp, self._sp, self._state(state), z_mm)

    def goto(self, state, x_mm: float, y_mm: float, z_mm: float, heading_steps: float | None,
             acceptance_mm: float | None = None, ahead=()) -> None:
        """Fly to a waypoint, then through ``ahead`` (see TwoPhaseGuidance.goto)."""
        n, flat = self._ahead(ahead)
        self._check(self._lib.hero_guidance_goto(
            self._gp, self._sp, self._state(state), float(x_mm), float(y_mm), float(z_mm), _heading(heading_steps),
            math.nan if acceptance_mm is None else float(acceptance_mm), n, flat))

    def set_ahead(self, ahead) -> None:
        """The waypoints after the target that the flight may flow into."""
        n, flat = self._ahead(ahead)
        self._check(self._lib.hero_guidance_set_ahead(self._gp, self._sp, n, flat))

    def reference(self, state) -> tuple[float, ...]:
        """Advance the reference one period and return x^h for ``state``; sets :attr:`feedforward`."""
        _STATE.pack_into(self._x, 0, *state)
        self._reference(self._gp, self._sp, self._xp)
        return _STATE.unpack_from(self.state, _REF_AT)

