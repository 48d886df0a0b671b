"""The air: mean wind, Dryden turbulence (MIL-HDBK-1797 low altitude), (1 - cos) gusts, drag on the plant."""

import math

import numpy as np
import pytest

from model.helicopter import HelicopterModel
from model.params import HelicopterParams
from model.units import Home
from model.wind import FT_M, KNOT_M_S, Gust, WindField, WindParams, turbulence_scales
from sitl.runtime.config import Config, ConfigError, load_config
from sitl.runtime.simulation import build_vehicle
from tools.fly import fly_pattern

T = 0.05
HOME = Home(37.4106, -6.0023)


def field(seed=1, **params):
    return WindField(WindParams(**params), T, np.random.default_rng(seed))


def test_direction_is_where_the_wind_blows_from():
    wx, wy, wz = field(speed_m_s=5.0, from_deg=270.0).sample(0.0, 3000.0, 0.0, 0.0)  # a westerly
    assert (wx, wy, wz) == pytest.approx((0.0, -5000.0, 0.0), abs=1e-9)  # towards the East (-y)
    wx, wy, _ = field(speed_m_s=2.0, from_deg=0.0).sample(0.0, 3000.0, 0.0, 0.0)  # a northerly
    assert (wx, wy) == pytest.approx((-2000.0, 0.0), abs=1e-9)


def test_dryden_scales_follow_mil_hdbk_1797_at_low_altitude():
    h_ft = 100.0
    s_uv, s_w, l_uv, l_w = turbulence_scales(WindParams(turbulence="moderate"), h_ft * FT_M)
    f = 0.177 + 0.000823 * h_ft
    assert s_w == pytest.approx(0.1 * 30 * KNOT_M_S)
    assert s_uv == pytest.approx(s_w / f ** 0.4)
    assert l_w == pytest.approx(h_ft * FT_M) and l_uv == pytest.approx(h_ft / f ** 1.2 * FT_M)
    light, severe = (turbulence_scales(WindParams(turbulence=t), 30.0)[1] for t in ("light", "severe"))
    assert light == pytest.approx(0.1 * 15 * KNOT_M_S) and severe == pytest.approx(0.1 * 45 * KNOT_M_S)
    # below 10 ft the handbook's 10 ft values hold
    assert turbulence_scales(WindParams(turbulence="light"), 0.5) == turbulence_scales(WindParams(turbulence="light"),
                                                                                        10 * FT_M)
    assert turbulence_scales(WindParams(turbulence="custom", sigma_m_s=1.5, length_m=40.0), 3.0) == (1.5, 1.5, 40, 40)


@pytest.mark.parametrize("level", ["light", "moderate"])
def test_turbulence_has_the_dryden_variance_and_correlation(level):
    wind = field(seed=7, speed_m_s=5.0, from_deg=90.0, turbulence=level)
    samples = np.array([wind.sample(k * T, 3000.0, 0.0, 0.0) for k in range(120_000)]) / 1000.0
    s_uv, s_w, l_uv, l_w = turbulence_scales(wind.params, 3.0)
    mean = np.array(wind.mean_mm_s) / 1000.0
    np.testing.assert_allclose(samples.mean(axis=0), mean, atol=0.15 * s_uv)
    np.testing.assert_allclose(samples.std(axis=0), [s_uv, s_uv, s_w], rtol=0.1)
    # u (along the wind, here -y) is first-order Gauss-Markov: correlation exp(-V dt / L) at lag dt
    u = samples[:, 1] - mean[1]
    lag = 20
    rho = np.corrcoef(u[:-lag], u[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-5.0 * lag * T / l_uv), abs=0.05)


def test_turbulence_is_the_seeds():
    a, b, c = field(seed=3, turbulence="severe"), field(seed=3, turbulence="severe"), field(seed=4, turbulence="severe")
    ra = [a.sample(k * T, 2000.0, 100.0, 0.0) for k in range(500)]
    assert ra == [b.sample(k * T, 2000.0, 100.0, 0.0) for k in range(500)]
    assert ra != [c.sample(k * T, 2000.0, 100.0, 0.0) for k in range(500)]


def test_a_discrete_gust_has_the_one_minus_cosine_shape():
    wind = field()
    wind.add_gust(Gust(start_s=1.0, amplitude_m_s=4.0, duration_s=2.0, from_deg=180.0, up_m_s=1.0))
    assert not wind.quiet
    assert wind.sample(0.5, 3000.0, 0.0, 0.0) == (0.0, 0.0, 0.0)
    quarter = wind.sample(1.5, 3000.0, 0.0, 0.0)
    assert quarter == pytest.approx((2000.0, 0.0, 500.0), abs=1e-6)  # from the South: towards North (+x)
    peak = wind.sample(2.0, 3000.0, 0.0, 0.0)
    assert peak == pytest.approx((4000.0, 0.0, 1000.0), abs=1e-6)
    assert wind.sample(3.5, 3000.0, 0.0, 0.0) == (0.0, 0.0, 0.0) and wind.quiet


def test_wind_parameters_are_checked():
    with pytest.raises(ValueError, match="turbulence must be one of"):
        WindParams(turbulence="stormy")
    with pytest.raises(ValueError, match="custom turbulence needs"):
        WindParams(turbulence="custom")
    with pytest.raises(ValueError, match="only for turbulence = 'custom'"):
        WindParams(turbulence="light", sigma_m_s=1.0)
    with pytest.raises(ValueError, match="speed_m_s"):
        WindParams(speed_m_s=-1.0)


def test_drag_pulls_the_helicopter_to_the_air_speed():
    heli = HelicopterModel(HelicopterParams(), T, z=10_000.0)
    heli.wind_mm_s = (3000.0, 0.0, 0.0)
    for _ in range(int(60 / T)):
        heli.step(HelicopterParams().hover_inputs)
    assert heli.vx == pytest.approx(3000.0, rel=0.01) and heli.vy == pytest.approx(0.0, abs=1e-6)
    still = HelicopterModel(HelicopterParams(drag_per_s=0.0), T, z=10_000.0)
    still.wind_mm_s = (3000.0, 0.0, 0.0)
    still.step(HelicopterParams().hover_inputs)
    assert still.vx == 0.0  # the source's model: no air


def test_the_disturbance_section_is_gone_with_a_pointer(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text("[disturbance]\ngust_mm_s2 = 300.0\n")
    with pytest.raises(ConfigError, match=r"\[disturbance\] is gone.*\[wind\].*\[sensors\]"):
        load_config(path)


def hover_error_mm(config, seconds=60.0, settle_s=30.0):
    """Largest distance (any axis) from the hold point, after ``settle_s`` of hovering."""
    v = build_vehicle(config, home=HOME)
    v.take_off()
    while not v.flying:
        v.step()
    worst = 0.0
    for k in range(int(seconds / T)):
        v.step()
        if k * T > settle_s:
            x, y, z = v.airframe.outputs()[:3]
            rx, ry, rz = v.airframe.reference()[:3]
            worst = max(worst, math.hypot(x - rx, y - ry), abs(z - rz))
    return worst


def test_hover_in_a_steady_5_m_s_wind_holds_within_10_cm_on_the_truth():
    assert hover_error_mm(Config().override("estimator", kind="truth").override("wind", speed_m_s=5.0,
                                                                                from_deg=270.0)) <= 100.0


def test_hover_in_a_steady_5_m_s_wind_on_the_kalman_estimate():
    # issue 12's figure, flown on the estimate: the LQI's integrals remove the steady offset
    assert Config().control.law == "lqi"
    assert hover_error_mm(Config().override("wind", speed_m_s=5.0, from_deg=270.0)) <= 100.0


def test_figure_eight_in_5_m_s_wind_with_moderate_turbulence():
    config = Config().override("wind", speed_m_s=5.0, from_deg=270.0, turbulence="moderate")
    result = fly_pattern(config, pattern="figure8", speed_m_s=1.0)
    assert result.completed and result.max_tracking_error_m <= 0.5
