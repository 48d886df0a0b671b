"""The recording of a flight that goes wrong, read back from a real .rrd: truth and estimate side by side,
the true and the estimated wind (series and arrows), the health bits and failsafe stage every step, and
the fault, failsafe and wind events as text on /events/faults."""

from __future__ import annotations

import numpy as np
import pytest

from recording_faults_support import GPS_OFF_S, WIND_CHANGE_S, record_fault_flight

from sitl.core.faults import HealthBit
from sitl.runtime.recording import layout as L, read_recording

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return read_recording(record_fault_flight(tmp_path_factory.mktemp("faults")))


def _between(t, values, lo, hi):
    keep = (t >= lo) & (t < hi)
    return values[keep]


def test_truth_and_estimate_side_by_side(recording):
    t, x = recording.series("x")
    te, est = recording.scalars(L.ESTIMATE_POSITION)
    assert est.shape == (len(t), 3)
    np.testing.assert_array_equal(te, t)
    _, truth_z = recording.series("z")
    t_err, err = recording.scalars(L.ESTIMATE_ERROR)  # every ERROR_EVERY_STEPS periods
    assert len(t_err) == pytest.approx(len(t) / L.ERROR_EVERY_STEPS, abs=2)
    at = np.searchsorted(t, t_err)
    np.testing.assert_array_equal(t[at], t_err)
    np.testing.assert_allclose(err[:, 2], np.abs(est[at, 2] - truth_z[at]), atol=1e-9)
    # the estimator is not the truth (sensor noise), but close while the GPS works
    settled = _between(t_err, err[:, 1], 10.0, GPS_OFF_S)
    assert 0.0 < settled.max() < 1.0
    for path in (L.ESTIMATE_VELOCITY, L.ESTIMATE_ATTITUDE):  # every ESTIMATE_EVERY_STEPS periods
        tv, values = recording.scalars(path)
        assert len(tv) == pytest.approx(len(t) / L.ESTIMATE_EVERY_STEPS, abs=2)
        assert values.shape == (len(tv), 3) and np.isfinite(values).all()


def test_true_and_estimated_wind_series_and_arrows(recording):
    t = recording.series("x")[0]
    wind = recording.held(L.WIND_TRUE, t)  # held between changes: its value at every step
    before = _between(t, wind, 10.0, GPS_OFF_S)
    # 5 m/s from the west: the air moves east, which is -y in the model frame
    np.testing.assert_allclose(before.mean(axis=0), [0.0, -5.0, 0.0], atol=0.05)
    after = _between(t, wind, WIND_CHANGE_S + 1.0, WIND_CHANGE_S + 10.0)
    north, west = after[:, 0].mean(), after[:, 1].mean()  # 3 m/s from the north, light turbulence: it blows south
    assert north < -1.5 and abs(west) < abs(north)
    t_est, estimated = recording.scalars(L.WIND_ESTIMATED)  # every WIND_EVERY_STEPS periods
    flying = _between(t_est, estimated, 15.0, GPS_OFF_S)
    assert np.isfinite(flying).all()
    assert flying[:, 1].mean() == pytest.approx(-5.0, abs=1.5)

    arrows = recording.temporal[L.WIND]
    vectors = arrows["Arrows3D:vectors"]
    origins = arrows["Arrows3D:origins"]
    assert len(vectors.values) == pytest.approx(len(t) / L.WIND_EVERY_STEPS, abs=2)
    assert all(s % L.WIND_EVERY_STEPS == 0 for s in vectors.step)
    k = int(np.searchsorted(vectors.t, 15.0))
    np.testing.assert_allclose(np.asarray(vectors.values[k]).reshape(3), wind[t == vectors.t[k]][0], atol=1e-5)
    _, x = recording.series("x")
    assert np.asarray(origins.values[k]).reshape(3)[0] == pytest.approx(x[t == vectors.t[k]][0], abs=1e-5)
    assert L.WIND_ESTIMATE in recording.temporal and L.ESTIMATE in recording.temporal


def test_health_bits_and_failsafe_every_step(recording):
    t = recording.series("x")[0]
    health = recording.held(L.STATUS_HEALTH, t)  # held between changes: its value at every step
    faults, stage = health[:, 0].astype(int), health[:, 1].astype(int)
    gps = (faults & (1 << HealthBit.GPS)) != 0
    assert not gps[t < GPS_OFF_S].any()
    assert gps[(t > GPS_OFF_S) & (t < 40.0)].all()
    assert not gps[t > 40.0].any()
    # hover on the lost GPS, landing 8 s later (gps_land_after_s)
    first_hover = t[stage == 1][0]
    first_landing = t[stage == 2][0]
    assert first_hover == pytest.approx(GPS_OFF_S, abs=0.1)
    assert first_landing - first_hover == pytest.approx(8.0, abs=0.1)
    servo = (faults & (1 << HealthBit.SERVO_THROTTLE)) != 0
    assert servo[(t > 40.0) & (t < 45.0)].all() and not servo[t > 45.0].any()


def test_fault_failsafe_and_wind_events_as_text(recording):
    events = recording.events("faults")
    texts = [text for _, _, _, text in events]
    assert any(text.startswith("fault: gps") for text in texts)
    assert "failsafe hover (stage 1): GPS lost" in texts
    assert "failsafe landing (stage 2): GPS lost" in texts
    assert "wind 3 m/s from 0 deg, turbulence light" in texts
    assert "fault cleared: gps" in texts and "fault cleared: servo throttle" in texts
    levels = {text: level for _, _, level, text in events}
    assert levels["failsafe hover (stage 1): GPS lost"] == "CRITICAL"
    t_fault = next(t for t, _, _, text in events if text.startswith("fault: gps"))
    assert t_fault == pytest.approx(GPS_OFF_S, abs=0.06)
    # none of them is left in the vehicle's own log
    assert not any("failsafe" in text for _, _, _, text in recording.events("vehicle"))
