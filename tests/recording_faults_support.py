"""A lockstep flight with wind, a GPS failure and its failsafe, a wind change and a servo failure, recorded:
shared by the recording tests (content, read back with the project's reader) and the SDK-type walk."""

from __future__ import annotations

from pathlib import Path

from model.units import Home
from model.wind import WindParams
from sitl.core.failsafe import FailsafeParams
from sitl.core.faults import Failure, FailureType, FailureUnit
from sitl.runtime.clock import make_clock
from sitl.runtime.config import Config
from sitl.runtime.participant import Participant
from sitl.runtime.recording import Recorder
from sitl.runtime.simulation import Simulation, build_vehicle

GPS_OFF_S = 20.0
WIND_CHANGE_S = 30.0
DURATION_S = 60.0
WIND = WindParams(speed_m_s=5.0, from_deg=270.0)
"""5 m/s from the west: the air moves east, -y in the model frame (x North, y West)."""


class FaultScript(Participant):
    """Take off in wind; the GPS off at GPS_OFF_S (hover, then land after 8 s); the wind turns at
    WIND_CHANGE_S; a servo slow for a while, cleared."""

    name = "fault script"

    def start(self, sim):
        sim.vehicle.take_off(5000.0)

    def before_step(self, sim):
        v = sim.vehicle
        t = v.time_s
        if t == GPS_OFF_S:
            v.inject_failure(Failure(FailureUnit.GPS, FailureType.OFF))
        elif t == WIND_CHANGE_S:
            v.change_wind(WindParams(speed_m_s=3.0, from_deg=0.0, turbulence="light"))
        elif t == 40.0:
            v.clear_failure(FailureUnit.GPS)
            v.inject_failure(Failure(FailureUnit.SERVO, FailureType.SLOW, 5))
        elif t == 45.0:
            v.clear_failures()


def record_fault_flight(tmp: Path, name: str = "faults.rrd") -> Path:
    config = Config(wind=WIND, failsafe=FailsafeParams(gps_land_after_s=8.0))
    vehicle = build_vehicle(config, home=Home(37.4, -6.0, 0.0))
    path = tmp / name
    recorder = Recorder(path, lockstep_batch=256)
    Simulation(vehicle, make_clock(config.period_s, 0.0), [FaultScript(), recorder], duration_s=DURATION_S).run()
    assert recorder.error is None
    return path
