"""Parameters with ranges: every in-range extreme still gives a take-off that completes; out-of-range sets are
refused with PARAM_ERROR, the full reason (chunked STATUSTEXT) and the value in force; a take-off that cannot
complete is reported, not left ACCEPTED and hanging. In lockstep on the in-process harness."""

from __future__ import annotations

import pytest

from mavlink_support import NAN, Harness

from protocol.mavlink.dialect import mavlink as mav
from protocol.mavlink.flavour import FLAVOURS
from protocol.mavlink.params import make_param_table
from sitl.core import tuning
from sitl.core.vehicle import FlightPhase

A = mav.MAV_RESULT_ACCEPTED
_FLIGHT = ("MIS_TAKEOFF_ALT", "HERO_TKOFF_H", "HERO_TOL_XY", "HERO_TOL_Z", "HERO_SPEED_CAP", "HERO_CLIMB",
           "HERO_SERVO_LAG", "MPC_XY_CRUISE", "HERO_BUF_CAP", "RTL_RETURN_ALT")


def _set(h: Harness, name: str, value: float):
    table = h.link.params
    d = table.defs[table.index[name]]
    h.send(mav.MAVLink_param_set_message(1, 1, name.encode(), table.encode(d, value), d.type))
    return h.take("PARAM_VALUE"), h.take("PARAM_ERROR")


def _takes_off(h: Harness) -> None:
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == A
    h.run_until(lambda: h.vehicle.phase is FlightPhase.FLYING, 60_000)
    assert not [t for t in h.take("STATUSTEXT") if "Takeoff failed" in t.text]


def _extremes():
    table = make_param_table(FLAVOURS["px4"])
    for name in _FLIGHT:
        d = table.defs[table.index[name]]
        yield pytest.param({name: d.lo}, id=f"{name}-min")
        yield pytest.param({name: d.hi}, id=f"{name}-max")
    lows = {n: table.defs[table.index[n]].lo for n in _FLIGHT if n != "HERO_TKOFF_H"}
    highs = {n: table.defs[table.index[n]].hi for n in _FLIGHT if n != "HERO_TKOFF_H"}
    yield pytest.param(lows, id="all-min")
    yield pytest.param(highs, id="all-max")


@pytest.mark.parametrize("values", list(_extremes()))
def test_every_in_range_extreme_still_takes_off(values):
    h = Harness()
    for name, value in values.items():
        echo, errors = _set(h, name, value)
        assert errors == [] and echo, name
    _takes_off(h)


def test_out_of_range_set_is_refused_with_param_error_and_the_whole_reason():
    h = Harness()
    for name, value in (("HERO_SERVO_LAG", 1e-9), ("HERO_CLIMB", 1e-9), ("HERO_TOL_XY", 1e6),
                        ("HERO_SPEED_CAP", 1e6), ("MPC_XY_CRUISE", NAN), ("MIS_TAKEOFF_ALT", -3.0)):
        tunable = {"HERO_SERVO_LAG": "servo_alpha", "HERO_CLIMB": "climb_rate_mm_s", "HERO_TOL_XY": "tolerance_xy_mm",
                   "HERO_SPEED_CAP": "speed_cap_mm_s", "MPC_XY_CRUISE": "waypoint_speed_mm_s",
                   "MIS_TAKEOFF_ALT": "takeoff_height_mm"}[name]
        old = tuning.get_tuning(h.vehicle, tunable)
        h.send(mav.MAVLink_param_set_message(1, 1, name.encode(), value, mav.MAV_PARAM_TYPE_REAL32))
        (error,) = h.take("PARAM_ERROR")
        assert error.param_id == name and error.error == mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
        assert error.param_index == h.link.params.index[name]
        (echo,) = h.take("PARAM_VALUE")
        assert echo.param_id == name  # the value in force, unchanged
        texts = h.take("STATUSTEXT")
        reason = "".join(t.text for t in texts)
        assert name in reason and "range" in reason
        assert len({t.id for t in texts}) == 1 and [t.chunk_seq for t in texts] == list(range(len(texts)))
        if len(reason) > 50:
            assert texts[0].id != 0
        assert tuning.get_tuning(h.vehicle, tunable) == old
    h.send(mav.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, mav.MAV_PARAM_TYPE_REAL32))
    (error,) = h.take("PARAM_ERROR")
    assert error.error == mav.MAV_PARAM_ERROR_DOES_NOT_EXIST and h.take("PARAM_VALUE") == []


def test_long_statustext_is_chunked_per_the_spec():
    h = Harness()
    t = h.link.telemetry
    (short,) = t.statustext(mav.MAV_SEVERITY_INFO, "x" * 50)
    assert (short.id, short.chunk_seq) == (0, 0)
    text = "".join(chr(65 + i % 26) for i in range(123))
    chunks = t.statustext(mav.MAV_SEVERITY_WARNING, text)
    assert [len(c.text) for c in chunks] == [50, 50, 23] and "".join(c.text for c in chunks) == text
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    exact = t.statustext(mav.MAV_SEVERITY_WARNING, "y" * 100)
    assert [len(c.text) for c in exact] == [50, 50, 0] and exact[0].id == chunks[0].id + 1


def test_a_takeoff_that_cannot_complete_is_reported_and_held():
    h = Harness()
    tuning.set_tuning(h.vehicle, "servo_alpha", 1e-9)  # outside the parameter's range: only the Python API allows it
    assert h.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == A
    assert h.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == A
    h.run_until(lambda: any("Takeoff failed" in t.text for t in h.inbox if t.get_type() == "STATUSTEXT"), 10_000)
    assert h.vehicle.phase is FlightPhase.TAKING_OFF and h.vehicle.hover and h.link.mode.value == "hold"
