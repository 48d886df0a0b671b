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
Q, R, N = weights(ControlParams())  # N: the servo rate's cross weight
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
    kappa = ExactKappa(P, T, Q, R, N=N) if method == "exact" else TableKappa(gain_table)
    worst = 0.0
    for yaw in ALL_YAWS:
        worst = max(worst, closed_loop_spectral_radius(*design_ab(P, T, yaw, LAW), kappa.gain(yaw)))
    assert worst < 0.995


@pytest.fixture(scope="module")
def gain_table():
    return build_gain_table(P, T, Q, R, N)


def test_table_agrees_with_the_closed_form_to_1e_9(gain_table):
    exact = ExactKappa(P, T, Q, R, N=N)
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
    pos = lqr_gain(*design_ab(P, T, 300, LAW), Q, R, N)
    neg = lqr_gain(*design_ab(P, T, -300, LAW), Q, R, N)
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
    table = build_gain_table(P, T, Q, R, N, step=8)
    exact = ExactKappa(P, T, Q, R, N=N)
    K = exact.gain(1004)
    assert np.max(np.abs(table.lookup(1004) - K)) / np.max(np.abs(K)) < 1e-3


def test_satura_clamps_and_rounds_to_integers():
    bounds = P.input_bounds
    u, clamped = satura([720.5, -600.2, 499.4, 360.49, 1e9], bounds)
    assert u == [721, -500, 499, 360, 1000] and clamped
    u, clamped = satura([0.4, -0.5, 0.5, 999.5, 1.0], bounds)
    assert u == [0, -1, 1, 1000, 1] and not clamped


def test_yaw_error_goes_the_short_way_round():
    kappa = ExactKappa(P, T, Q, R, N=N)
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
    exact = ExactKappa(P, T, Q, R, N=N)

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


# -- the envelope, the trajectory, the servo lag in the design, integral action -----------------

from model.guidance import TwoPhaseGuidance  # noqa: E402
from model.marvin import MAX_SPECTRAL_RADIUS, MarvinAirframe, design_controller, lagged_spectral_radius  # noqa: E402
from model.params import SERVO_ALPHA_MIN, GuidanceParams  # noqa: E402
from tools.fly import path_distances  # noqa: E402

ENV = EnvelopeParams()


def test_the_envelope_is_configuration_with_a_marvin_class_default():
    assert ENV.cruise_speed_mm_s >= 8000
    assert ENV.clamp_speed(5000) == 5000 and ENV.clamp_speed(2**31 - 1) == ENV.cruise_speed_mm_s
    with pytest.raises(ValueError, match="accel_mm_s2 must be at most g/2"):
        EnvelopeParams(accel_mm_s2=6000)
    with pytest.raises(ValueError, match="yaw_rate_steps_s"):
        EnvelopeParams(yaw_rate_steps_s=-1)


def _perfect_flight(waypoints, speed_mm_s, *, through=True, envelope=ENV, limit_s=400.0):
    """Guidance alone, flown by a vehicle that is always on its reference; returns the references
    (11 columns) followed by the planned path's point (x, y: what the reference flown smooths)."""
    g = TwoPhaseGuidance(GuidanceParams(), envelope, T, P)
    state = [0.0, 0.0, 3000.0, 0, 0, 0, 0, 0, 0.0, 0, P.E6]
    g.hold(state)
    g.speed_mm_s = speed_mm_s
    ahead = lambda k: tuple((*w, None) for w in waypoints[k + 1:]) if through else ()  # noqa: E731
    k = 0
    g.goto(state, *waypoints[0], None, None, ahead(0))
    refs = []
    for _ in range(int(limit_s / T)):
        state = list(g.reference(state))
        refs.append(state + [g.rx, g.ry])
        if k < len(waypoints) and g.arrived:
            k += 1
            if k < len(waypoints):
                g.goto(state, *waypoints[k], None, None, ahead(k))
        elif k == len(waypoints) and state[3] == state[4] == 0.0:
            break  # at rest after the last one
    assert k == len(waypoints), "the reference did not get through the waypoints"
    return np.array(refs)


ARC = [(10000.0 * math.cos(a) - 10000.0, 10000.0 * math.sin(a), 3000.0)
       for a in np.linspace(0, math.pi, 25)[1:]]


def test_the_reference_is_smooth_inside_the_envelope_and_never_cuts_a_corner():
    refs = _perfect_flight(ARC, 20000.0)
    v = refs[:, 3:5]
    speed = np.hypot(*v.T)
    assert speed.max() <= ENV.cruise_speed_mm_s * 1.001
    dv = np.diff(v, axis=0) / T  # the acceleration: continuous velocity, bounded acceleration
    assert np.hypot(*dv.T).max() <= math.hypot(ENV.accel_mm_s2, ENV.lateral_accel_mm_s2) * 1.01
    dspeed = np.diff(speed) / T
    assert np.abs(dspeed).max() <= ENV.accel_mm_s2 * 1.01
    assert np.abs(np.diff(dspeed) / T).max() <= ENV.jerk_mm_s3 * 1.01  # along the path: bounded jerk
    polyline = np.array([(0.0, 0.0, 3000.0), *ARC])
    planned = np.column_stack([refs[:, 11:13], refs[:, 2]])
    assert path_distances(planned, polyline).max() <= GuidanceParams().corner_deviation_mm + 1e-6
    # the reference flown is the planned one smoothed and lifted out of the turns by what the
    # smoothing rounds them inwards (corner_lift_s2 x the centripetal acceleration): what is left
    # is a residual of a few mm (measured 33 mm in all; 101 mm without the lift, 6 stages of 0.1 s)
    assert path_distances(refs[:, :3], polyline).max() <= GuidanceParams().corner_deviation_mm + 10.0
    # it flies through the gentle corners: never slower, between start and end, than the turns allow
    angle = np.arctan2(refs[:, 1], refs[:, 0] + 10000.0)
    cruising = speed[(angle > 0.25 * math.pi) & (angle < 0.75 * math.pi)]
    assert cruising.min() > 0.9 * math.sqrt(ENV.lateral_accel_mm_s2 * 9000.0)


def test_a_corner_without_a_successor_is_a_stop_on_the_waypoint():
    refs = _perfect_flight([(8000.0, 0.0, 3000.0), (8000.0, 8000.0, 3000.0)], 2000.0, through=False)
    at_corner = np.hypot(refs[:, 0] - 8000.0, refs[:, 1]) < 1.0
    assert at_corner.any() and np.hypot(*refs[at_corner, 3:5].T).min() == 0.0
    square = np.array([(0.0, 0.0, 3000.0), (8000.0, 0.0, 3000.0), (8000.0, 8000.0, 3000.0)])
    assert path_distances(refs[:, :3], square).max() < 1e-6  # the reference is on the legs


def test_a_commanded_speed_is_flown_and_braked_for_the_stop_at_the_end():
    refs = _perfect_flight([(60000.0, 0.0, 3000.0)], 5000.0)
    speed = np.hypot(*refs[:, 3:5].T)
    assert speed.max() == pytest.approx(5000.0, rel=1e-3)
    assert speed[-1] == 0.0 and refs[-1, 0] == pytest.approx(60000.0, abs=1.0)


@pytest.mark.parametrize("law", ["lqi", "lqr"])
@pytest.mark.parametrize("alpha", [1.0, 0.5, 0.2, SERVO_ALPHA_MIN])
def test_the_design_with_the_servo_lag_is_stable_for_every_accepted_alpha(law, alpha):
    heli = HelicopterParams(servo_alpha=alpha)
    ctl = design_controller(heli, ControlParams(law=law), T)
    assert ctl.layout.size == (20 if law == "lqi" else 16)
    for yaw in (0, 700, -1500):
        assert closed_loop_spectral_radius(*design_ab(heli, T, yaw, law), ctl.kappa.gain(yaw)) < 1
    assert lagged_spectral_radius(heli, T, ctl.kappa.gain(0.0)) <= MAX_SPECTRAL_RADIUS


def test_a_servo_lag_the_design_cannot_stabilise_is_refused_with_the_reason():
    with pytest.raises(ValueError, match=r"servo_alpha must be in \[0.1, 1\].*cannot stabilise"):
        HelicopterParams(servo_alpha=1e-9)
    # the source's law is designed without the lag: with a slow servo its loop is unstable (1.04 on
    # the source's drag-free model, where issue 11 measured it; the default drag damps it to 1.039)
    with pytest.raises(ValueError, match="seed law does not stabilise this servo lag.*1.04"):
        design_controller(HelicopterParams(servo_alpha=0.1, drag_per_s=0.0), ControlParams(law="seed"), T)
    with pytest.raises(ValueError, match="seed law does not stabilise this servo lag.*1.03"):
        design_controller(HelicopterParams(servo_alpha=0.1), ControlParams(law="seed"), T)
    af = MarvinAirframe(P, ControlParams(), GuidanceParams(), T, z=3000.0)
    with pytest.raises(ValueError, match="servo_alpha"):
        af.retune(GuidanceParams(), servo_alpha=0.01)
    assert af.params.servo_alpha == P.servo_alpha and af.plant.params.servo_alpha == P.servo_alpha
    af.retune(GuidanceParams(), servo_alpha=0.2)  # accepted: the controller is redesigned for it
    assert af.controller.alpha == 0.2 and af.plant.params.servo_alpha == 0.2


def test_the_servo_rate_weight_is_a_cross_weight_on_the_lag_states():
    Qr, Rr, Nr = weights(ControlParams(rate=(0.0, 0.01, 0.02, 0.0, 0.0)))
    assert Nr[12, 1] == -0.01 and Nr[13, 2] == -0.02 and np.count_nonzero(Nr) == 2  # spx, spy applied
    assert Qr[12, 12] == 0.01 and Rr[2, 2] == pytest.approx(ControlParams().r[2] + 0.02)
    assert weights(ControlParams(law="seed"))[2] is None  # no lag states: the seed law is unchanged
    assert weights(ControlParams(rate=(0.0,) * 5))[2] is None
    with pytest.raises(ValueError, match=r"rate\[1\] \(spx\) must be finite and >= 0"):
        ControlParams(rate=(0.0, -1.0, 0.0, 0.0, 0.0))
    # (u - ua)' S (u - ua) is what the cross weight adds to the cost: K is that LQR (control.dlqr agrees)
    control = pytest.importorskip("control")
    A, B = design_ab(P, T, 300.0, "lqi")
    np.testing.assert_allclose(ExactKappa(P, T, Qr, Rr, N=Nr).gain(300.0), control.dlqr(A, B, Qr, Rr, Nr)[0],
                               rtol=1e-7, atol=1e-9)


def test_the_closed_form_holds_with_the_lag_and_integral_states():
    for law in ("lqr", "lqi"):
        Qa, Ra, Na = weights(ControlParams(law=law))
        exact, lin = ExactKappa(P, T, Qa, Ra, N=Na), LinKappa(P, T, Qa, Ra, N=Na)
        for yaw in (-1800, -300, 0, 911, 2048):
            K = lin.gain(yaw)
            np.testing.assert_allclose(exact.gain(yaw), K, rtol=1e-7, atol=1e-9 * np.abs(K).max())


_PARAMETERS = ("k1", "k2", "k3", "k4", "E1", "E2", "E3", "E4x", "E4y", "E5x", "E5y", "E6", "E7", "E8",
               "E9", "E10")


def _hover_offset(law, seed, spread=0.12):
    """Largest position (mm) and yaw (deg) error, 30..40 s into a hover, of a controller designed
    on the nominal parameters flying a plant with each parameter off by up to +-spread."""
    from dataclasses import replace

    rng = np.random.default_rng(seed)
    true = replace(P, **{n: getattr(P, n) * (1 + rng.uniform(-spread, spread)) for n in _PARAMETERS})
    af = MarvinAirframe(P, ControlParams(law=law), GuidanceParams(), T, z=10_000.0, yaw_steps=300.0)
    af.plant.set_params(true)
    target = af.guidance.target
    worst_mm = worst_deg = 0.0
    for k in range(int(40 / T)):
        af.step()
        if k * T >= 30:
            o = af.outputs()
            worst_mm = max(worst_mm, math.dist(o[:3], target[:3]))
            worst_deg = max(worst_deg, abs(math.remainder(o[8] - target[3], W360)) * 360 / W360)
    return worst_mm, worst_deg


@pytest.mark.parametrize("seed", range(4))
def test_integral_action_removes_the_offsets_of_a_mismatched_model(seed):
    worst_mm, worst_deg = _hover_offset("lqi", seed)
    assert worst_mm <= 10.0 and worst_deg <= 0.2
    plain_mm, plain_deg = _hover_offset("seed", seed)  # the source's law keeps an offset
    assert plain_mm > 10.0 * max(worst_mm, 0.1) or plain_deg > 10.0 * max(worst_deg, 0.01)


@pytest.mark.parametrize("compiled", [False, True])
def test_the_cyclic_holds_its_last_command_while_the_law_moves_it_less_than_the_hold(compiled):
    from model.kernel.physics import CompiledLqrController

    cls = CompiledLqrController if compiled else LqrController
    ref = [0.0, 0.0, 3000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, P.E6]

    def cyclic_x(hold):
        ctl = design_controller(P, ControlParams(cyclic_hold_units=hold), T, controller_class=cls)
        per_step = ctl.kappa.gain(0.0)[1][6]  # spx per step of roll error
        # a roll error that moves the law's spx by up to 0.7 units about its hover value, back and forth
        return [ctl.actuation([*ref[:6], -0.7 * math.sin(0.7 * k) / per_step, *ref[7:]], ref, integrate=False)[1]
                for k in range(60)]

    assert len(set(cyclic_x(0.0))) == 3  # plain rounding: a unit either way, back and forth
    assert len(set(cyclic_x(ControlParams().cyclic_hold_units))) == 1  # held
    assert design_controller(P, ControlParams(law="seed"), T, controller_class=cls).cyclic_hold == 0.0
    with pytest.raises(ValueError, match="cyclic_hold_units must be finite and >= 0"):
        ControlParams(cyclic_hold_units=-1.0)


def test_integrals_do_not_wind_up_while_the_inputs_saturate():
    ctl = design_controller(P, ControlParams(), T)
    state = [0, 0, 3000, 0, 0, 0, 0, 0, 0, 0, P.E6]
    far = [0, 0, 3000 + 1e6, 0, 0, 0, 0, 0, 0, 0, P.E6]  # an error that saturates the collective
    ctl.actuation(state, far)
    assert ctl.saturated and ctl.integrals == [0.0, 0.0, 0.0, 0.0]
    near = [30.0, -20.0, 3010.0, 0, 0, 0, 0, 0, 5.0, 0, P.E6]
    ctl.actuation(state, near)
    assert not ctl.saturated and ctl.integrals[2] == pytest.approx(T * -10.0)
    ctl.actuation(state, near, integrate=False)  # e.g. on the ground
    assert ctl.integrals[2] == pytest.approx(T * -10.0)
