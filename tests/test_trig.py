"""model.units.sincos_steps, the sine and cosine of an angle in steps, and its compiled twins.

Its accuracy against libm (math.sin / math.cos) and, where mpmath is installed, against the exact
values; its exact cases (quarter turns, zeros, huge and non-finite angles); and physics.h's
``hero_sincos_steps`` (scalar) and ``hero_sincos_steps_vd`` (lane by lane) giving its very bits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from model.kernel.build import KernelUnavailable
from model.units import RAD_PER_STEP, W360, sincos_steps

HALF = W360 / 2


def angles(seed: int = 1) -> list[float]:
    """A dense grid (1/16 step) and uniform random angles over (-W360/2, W360/2]."""
    rng = np.random.default_rng(seed)
    dense = np.arange(-HALF * 16 + 1, HALF * 16 + 1) / 16.0
    return [*dense.tolist(), *rng.uniform(-HALF, HALF, 100_000).tolist()]


def reduced_libm(b: float) -> tuple[float, float]:
    """math.sin and math.cos of the angle reduced by quarter turns in steps, as sincos_steps reduces it."""
    q = round(b / 1024.0)
    a = (b - 1024.0 * q) * RAD_PER_STEP
    s, c = math.sin(a), math.cos(a)
    return ((s, c), (c, -s), (-s, -c), (-c, s))[q % 4]


def ulps(x: float, ref: float) -> float:
    """|x - ref| in units of the last place of ref (an exact zero must be matched exactly)."""
    if ref == 0.0:
        return 0.0 if x == 0.0 else math.inf
    return abs(x - ref) / math.ulp(ref)


def test_within_an_ulp_of_libm_on_the_reduced_angle():
    """The polynomials' own error: 1.0 ulp measured (the argument a is the same double for both)."""
    worst = max(max(ulps(s, rs), ulps(c, rc))
                for b in angles() for (s, c), (rs, rc) in [(sincos_steps(b), reduced_libm(b))])
    assert worst <= 1.0


def test_close_to_libm_of_the_angle_in_radians():
    """Off math.sin(b * RAD_PER_STEP) by at most 3.5 * 2**-53 measured: that argument's rounding
    (up to 2**-52 rad near a half turn), not this function's."""
    worst = max(max(abs(s - math.sin(b * RAD_PER_STEP)), abs(c - math.cos(b * RAD_PER_STEP)))
                for b in angles() for s, c in [sincos_steps(b)])
    assert worst < 2.0 ** -51


def test_within_two_ulps_of_the_exact_values():
    """Against sin and cos of 2 pi b / W360 in 50 digits: 1.63 ulp measured here (1.71 over 250,000
    angles)."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 50
    worst = 0.0
    for b in angles(2)[::5]:
        s, c = sincos_steps(b)
        turn = mp.mpf(b) / W360
        exact_s = 0.0 if b % 2048 == 0 else float(mp.sin(2 * mp.pi * turn))
        exact_c = 0.0 if b % 2048 == 1024 else float(mp.cos(2 * mp.pi * turn))
        worst = max(worst, abs(s - mp.sin(2 * mp.pi * turn)) / math.ulp(exact_s) if exact_s else ulps(s, 0.0),
                    abs(c - mp.cos(2 * mp.pi * turn)) / math.ulp(exact_c) if exact_c else ulps(c, 0.0))
    assert worst <= 1.75


@pytest.mark.parametrize("b, expected", [
    (0.0, (0.0, 1.0)), (-0.0, (0.0, 1.0)),
    (1024.0, (1.0, -0.0)), (-1024.0, (-1.0, 0.0)), (2048.0, (-0.0, -1.0)), (-2048.0, (-0.0, -1.0)),
    (4096.0, (0.0, 1.0)), (1e300, (0.0, 1.0)), (-1.7976931348623157e308, (0.0, 1.0)),
    (5e-324, (0.0, 1.0)), (1e-300, (1e-300 * RAD_PER_STEP, 1.0)),
])
def test_exact_cases(b, expected):
    """Quarter turns are exact (zeros signed by the quadrant's negation, not by b: sin(-0.0) is +0.0),
    a huge angle is a whole number of turns, a tiny one its radians."""
    assert [math.copysign(1.0, v) * abs(v) for v in sincos_steps(b)] == list(expected)
    assert [math.copysign(1.0, v) for v in sincos_steps(b)] == [math.copysign(1.0, v) for v in expected]


def test_eighth_turns_are_libm_s():
    assert sincos_steps(512.0) == (math.sin(math.pi / 4), math.cos(math.pi / 4))
    assert sincos_steps(-512.0) == (-math.sin(math.pi / 4), math.cos(math.pi / 4))


def test_odd_even_and_periodic_to_the_bit():
    """The reduction is exact and its rounding of ties symmetric: sin(-b) = -sin(b), cos(-b) = cos(b),
    and whole turns more or less (where adding them is exact; or 2**61 + 512 steps, a huge angle first
    reduced by fmod) the same bits."""
    for b in angles(3)[::7]:
        s, c = sincos_steps(b)
        assert sincos_steps(-b) == (-s, c)
        if b + W360 - W360 == b and b - 3 * W360 + 3 * W360 == b:
            assert sincos_steps(b + W360) == (s, c) == sincos_steps(b - 3 * W360)
    assert sincos_steps(2.0 ** 61 + 512) == sincos_steps(512.0)
    assert sincos_steps(-(2.0 ** 62) - 1024) == sincos_steps(-1024.0)


@pytest.mark.parametrize("b", [math.nan, math.inf, -math.inf])
def test_not_finite_is_nan(b):
    assert all(math.isnan(v) for v in sincos_steps(b))


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit patterns, any NaN matching any NaN."""
    return bool(np.all((a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))))


def test_compiled_scalar_and_lanes_give_the_python_bits():
    try:
        from model.kernel import physics
        lib = physics.library()
    except KernelUnavailable as exc:
        pytest.skip(f"compiled kernel unavailable: {exc}")
    rng = np.random.default_rng(4)
    special = [0.0, -0.0, 512.0, -512.0, 1024.0, -1024.0, 1536.0, 2048.0, -2048.0, 511.99999999999994,
               5e-324, 1e-300, 2.0 ** 60, 2.0 ** 60 + 4096, 2.0 ** 61 + 512, -1e300, math.inf, -math.inf, math.nan]
    b = np.concatenate([rng.uniform(-HALF, HALF, 100_000), rng.uniform(-50, 50, 20_000),
                        rng.choice([-1.0, 1.0], 20_000) * 10.0 ** rng.uniform(-320, 308, 20_000), special])
    b = np.concatenate([b, b[:3]])  # a length no vector width divides: the last vector is padded
    expected = np.array([sincos_steps(v) for v in b.tolist()])
    for name in ("hero_sincos_steps_array", "hero_sincos_steps_lanes"):
        s, c = np.empty_like(b), np.empty_like(b)
        getattr(lib, name)(b.ctypes.data, s.ctypes.data, c.ctypes.data, len(b))
        assert same_bits(s, expected[:, 0]) and same_bits(c, expected[:, 1]), name
