"""The MARVIN-derived model, its linearisation, the LQR and kappa(yaw)."""

import math

import numpy as np
import pytest

from model.controller import LqrController, satura
from model.helicopter import HelicopterModel
from model.kappa import (ExactKappa, LinKappa, SymmetryError, TableKappa, YAW_COLUMNS,
                         build_gain_table, weights)
from model.linear import controllability_ranks, design_ab, design_layout, linearize
from model.lqr import closed_loop_spectral_radius, lqr_gain
from model.params import ControlParams, EnvelopeParams, HelicopterParams
from model.units import W360, Home, normalize_rad, normalize_steps

P = HelicopterParams()
T = 0.05
Q, R = weights(ControlParams())
LAW = ControlParams().law
ALL_YAWS = range(-W360 // 2 + 1, W360 // 2 + 1)


def test_hover_does_not_drift_at_all_over_ten_minutes():
    heli = HelicopterModel(P, T, x=1234.0, y=-567.0, z=10_000.0, yaw_steps=300)
    start = heli.outputs()
    for _ in range(int(600 / T)):
        heli.step(P.hover_inputs)
    assert heli.outputs() == start


def test_hover_inputs_follow_the_source():
    spc, spx, spy, sph, sth = P.hover_inputs
    assert (spc, spx, spy, sph) == (720, 0, 0, 360)
    assert sth == pytest.approx(533.157, abs=1e-3)
    assert P.hover_residuals() == pytest.approx({"lift": 0.0, "tail": 0.0, "sth": 0.0}, abs=1e-12)


def test_ground_contact_stops_the_fall_and_zeroes_velocities():
    heli = HelicopterModel(P, T, z=500.0)
    for _ in range(200):
        heli.step((0, 0, 0, 360, 0))  # no collective: it falls
    assert heli.z == 0.0 and heli.vz == 0.0 and heli.on_ground
    assert (heli.vx, heli.vy, heli.Wx, heli.Wy, heli.Wz) == (0.0, 0.0, 0.0, 0.0, 0.0)


def test_servo_lag_is_first_order():
    heli = HelicopterModel(HelicopterParams(servo_alpha=0.25), T, z=5000.0)
    heli.step((800, 0, 0, 360, 533))
    assert heli.u_applied[0] == pytest.approx(720 + 0.25 * 80)


def _numeric_jacobians(yaw):
    lin = linearize(P, T, yaw)
    x0 = lin.x_hover.copy()
    x0[2] = 10_000.0

    def f(x, u):
        m = HelicopterModel(HelicopterParams(servo_alpha=1.0), T)
        m.set_state(x)
        m.step(u)
        return np.array(m.state())

    A = np.column_stack([(f(x0 + h, lin.u_hover) - f(x0 - h, lin.u_hover)) / 2e-3
                         for h in np.eye(11) * 1e-3])
    B = np.column_stack([(f(x0, lin.u_hover + h) - f(x0, lin.u_hover - h)) / 2e-3
                         for h in np.eye(5) * 1e-3])
    return lin, A, B


@pytest.mark.parametrize("yaw", [0, 1, 511, -777, 1500, -2000])
def test_exact_jacobians_match_finite_differences(yaw):
    lin, A, B = _numeric_jacobians(yaw)
    np.testing.assert_allclose(lin.A, A, atol=1e-6)
    np.testing.assert_allclose(lin.B, B, atol=1e-6)


def test_outputs_add_roll_and_pitch_rates_from_the_cyclic():
    lin = linearize(P, T, 0)
    assert lin.C.shape == (13, 11) and lin.D.shape == (13, 5)
    assert lin.D[9, 1] == P.E4x / P.E5x and lin.D[10, 2] == P.E4y / P.E5y


def test_linearised_pair_is_controllable_and_observable():
    for yaw in (0, 700, -1400, 2048):
        ranks = controllability_ranks(linearize(P, T, yaw))
        assert ranks == {"M": 11, "Ms": 13, "N": 11}


@pytest.mark.parametrize("method", ["exact", "table"])
def test_closed_loop_is_stable_at_every_integer_yaw(method, gain_table):
    kappa = ExactKappa(P, T, Q, R) if method == "exact" else TableKappa(gain_table)
    worst = 0.0
    for yaw in ALL_YAWS:
        worst = max(worst, closed_loop_spectral_radius(*design_ab(P, T, yaw, LAW), kappa.gain(yaw)))
    assert worst < 0.995


@pytest.fixture(scope="module")
def gain_table():
    return build_gain_table(P, T, Q, R)


def test_table_agrees_with_the_closed_form_to_1e_9(gain_table):
    exact = ExactKappa(P, T, Q, R)
    worst = 0.0
    for yaw in ALL_YAWS:
        K = exact.gain(yaw)
        worst = max(worst, np.max(np.abs(gain_table.lookup(yaw) - K)) / np.max(np.abs(K)))
    assert worst < 1e-9


def test_parity_is_detected_from_the_solutions(gain_table):
    # only the x, y, vx, vy columns vary, as the source says; each is even or odd
    varying = ~gain_table.constant
    assert set(np.nonzero(varying.any(axis=0))[0]) <= set(design_layout(LAW).yaw_columns)
    assert set(YAW_COLUMNS) <= set(design_layout(LAW).yaw_columns)
    pos = lqr_gain(*design_ab(P, T, 300, LAW), Q, R)
    neg = lqr_gain(*design_ab(P, T, -300, LAW), Q, R)
    for i, j in zip(*np.nonzero(varying)):
        expected = 1 if math.isclose(neg[i, j], pos[i, j], rel_tol=1e-6) else -1
        assert gain_table.parity[i, j] == expected
        assert math.isclose(neg[i, j], expected * pos[i, j], rel_tol=1e-6, abs_tol=1e-12)


def test_a_q_that_breaks_the_symmetry_is_reported():
    cross = Q.copy()
    cross[0, 1] = cross[1, 0] = 0.5 * Q[0, 0]
    with pytest.raises(SymmetryError, match="neither even nor odd"):
        build_gain_table(P, T, cross, R, step=64)
    with pytest.raises(SymmetryError, match="rotation-invariant"):
        ExactKappa(P, T, cross, R)


def test_unequal_xy_weights_refuse_the_closed_form_but_tabulate_correctly():
    unequal = Q.copy()
    unequal[0, 0] *= 3
    with pytest.raises(SymmetryError, match="x/y weights differ"):
        ExactKappa(P, T, unequal, R)
    table = build_gain_table(P, T, unequal, R, step=32)
    lin = LinKappa(P, T, unequal, R)
    for yaw in (-1024, -512, -64, 64, 1024):  # tabulated yaws, mirrored by the detected parity
        K = lin.gain(yaw)
        np.testing.assert_allclose(table.lookup(yaw), K, rtol=1e-8, atol=1e-10 * np.abs(K).max())


def test_coarse_tables_interpolate_between_samples():
    table = build_gain_table(P, T, Q, R, step=8)
    exact = ExactKappa(P, T, Q, R)
    K = exact.gain(1004)
    assert np.max(np.abs(table.lookup(1004) - K)) / np.max(np.abs(K)) < 1e-3


def test_satura_clamps_and_rounds_to_integers():
    bounds = P.input_bounds
    u, clamped = satura([720.5, -600.2, 499.4, 360.49, 1e9], bounds)
    assert u == [721, -500, 499, 360, 1000] and clamped
    u, clamped = satura([0.4, -0.5, 0.5, 999.5, 1.0], bounds)
    assert u == [0, -1, 1, 1000, 1] and not clamped


def test_yaw_error_goes_the_short_way_round():
    kappa = ExactKappa(P, T, Q, R)
    state = [0, 0, 3000, 0, 0, 0, 0, 0, W360 / 2 - 10, 0, P.E6]
    ref = list(state)
    ref[8] = -W360 / 2 + 10  # 20 steps further counter-clockwise, across the wrap
    u_wrap = LqrController(P, kappa, T).actuation(state, ref)  # a fresh controller each: it has state
    ref[8] = state[8] + 20
    assert LqrController(P, kappa, T).actuation(state, ref) == u_wrap
    ref[8] = state[8] - W360 + 20  # the same heading, a turn further round
    assert LqrController(P, kappa, T).actuation(state, ref) == u_wrap


def test_angles_and_geography_round_trip():
    assert normalize_steps(W360 / 2) == W360 / 2 and normalize_steps(-W360 / 2) == W360 / 2
    assert normalize_rad(-math.pi) == math.pi
    home = Home(37.4106, -6.0023, 12.0)
    x, y, z = home.to_model(37.4115, -6.0010, 2500.0)
    assert x > 0 and y < 0 and z == 2500.0  # north-east of home: +x North, -y (East)
    lat, lon = home.to_geographic(x, y)
    assert lat == pytest.approx(37.4115, abs=1e-12) and lon == pytest.approx(-6.0010, abs=1e-12)
    assert Home.model_to_enu(*Home.enu_to_model(5.0, -2.5, 3.0)) == pytest.approx((5.0, -2.5, 3.0))


def test_parameters_are_validated_with_a_clear_message():
    with pytest.raises(ValueError, match="k1 must be a finite number > 0"):
        HelicopterParams(k1=-1)
    with pytest.raises(ValueError, match="q needs 11 weights"):
        ControlParams(q=(1.0,) * 3)
    with pytest.raises(ValueError, match="cruise_speed_mm_s"):
        EnvelopeParams(cruise_speed_mm_s=0)


def test_compiled_exact_law_equals_the_generic_matrix_product():
    exact = ExactKappa(P, T, Q, R)

    class Generic(TableKappa):
        def __init__(self):
            self.layout = exact.layout

        def gain(self, yaw_steps):
            return exact.gain(yaw_steps)

    bounded = ControlParams(max_position_error_mm=400.0, max_velocity_error_mm_s=700.0)
    fast, generic = LqrController(P, exact, T, bounded), LqrController(P, Generic(), T, bounded)
    rng = np.random.default_rng(1)
    saturated = 0
    for _ in range(500):
        state = [*rng.normal(0, 800, 3), *rng.normal(0, 500, 3), *rng.normal(0, 30, 2),
                 rng.uniform(-2048, 2048), rng.normal(0, 20), 1120 + rng.normal(0, 20)]
        ref = [*rng.normal(0, 800, 3), *rng.normal(0, 500, 3), 0.0, 0.0, rng.uniform(-2048, 2048), 0.0, 1120.0]
        assert fast.actuation(state, ref) == generic.actuation(state, ref)
        assert fast.saturated == generic.saturated
        saturated += fast.saturated
    assert 0 < saturated < 500  # both the clamped and the linear cases were compared
