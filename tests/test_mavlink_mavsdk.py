"""MAVSDK (the native Python binding, pinned 4.x) flies the helicopter unchanged, for each flavour:
discover, telemetry and health, take-off altitude, a mission with speeds uploaded and downloaded
identical, arm, take off, start, mission finished at the last waypoint, land, on the ground."""

from __future__ import annotations

import math

import pytest

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK (pip install 'hero-sitl[test]') is not installed")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

from mavlink_support import HOME, SimThread, running, wait_until  # noqa: E402

from sitl.core.vehicle import FlightPhase  # noqa: E402

NAN = float("nan")


def _item(north_m, east_m, alt_m, speed_m_s=NAN, fly_through=False, radius_m=1.0):
    lat, lon = HOME.to_geographic(north_m * 1e3, -east_m * 1e3)
    return MissionItem(lat, lon, alt_m, speed_m_s, fly_through, NAN, NAN, MissionItem.CameraAction.NONE, NAN, NAN,
                       radius_m, NAN, NAN, MissionItem.VehicleAction.NONE)


def _same(a: MissionItem, b: MissionItem) -> bool:
    def eq(x, y, tol):
        return (math.isnan(x) and math.isnan(y)) or abs(x - y) <= tol

    return (eq(a.latitude_deg, b.latitude_deg, 1e-7) and eq(a.longitude_deg, b.longitude_deg, 1e-7)
            and eq(a.relative_altitude_m, b.relative_altitude_m, 1e-3) and eq(a.speed_m_s, b.speed_m_s, 1e-4)
            and a.is_fly_through == b.is_fly_through and eq(a.acceptance_radius_m, b.acceptance_radius_m, 1e-4)
            and a.vehicle_action == b.vehicle_action)


@pytest.fixture
def sdk():
    instance = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    yield instance
    instance.destroy()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot", "generic"])
def test_mavsdk_flies_a_mission(flavour, sdk):
    with running(flavour=flavour, speedup=25) as sim:
        sdk.add_any_connection(f"udpout://127.0.0.1:{sim.port()}")
        drone = sdk.first_autopilot(15.0)
        assert drone is not None and drone.is_connected()
        telemetry, action, mission = Telemetry(drone), Action(drone), Mission(drone)

        # telemetry and health
        wait_until(lambda: telemetry.health_all_ok() and telemetry.health().is_armable, 15, what="health all ok")
        position = telemetry.position()
        assert position.latitude_deg == pytest.approx(HOME.lat_deg, abs=1e-6)
        assert position.absolute_altitude_m == pytest.approx(HOME.alt_m, abs=0.1)
        assert telemetry.home().absolute_altitude_m == pytest.approx(HOME.alt_m, abs=0.01)
        assert telemetry.landed_state() == LandedState.ON_GROUND and not telemetry.armed()
        assert telemetry.flight_mode() == FlightMode.HOLD
        assert telemetry.battery().remaining_percent > 0
        # SYSTEM_TIME, ALTITUDE and the return altitude parameter of each flavour
        wait_until(lambda: telemetry.unix_epoch_time() > 1_600_000_000 * 10**6, 10, what="unix epoch time")
        wait_until(lambda: not math.isnan(telemetry.altitude().altitude_amsl_m), 10, what="ALTITUDE")
        assert telemetry.altitude().altitude_amsl_m == pytest.approx(HOME.alt_m, abs=0.2)
        if flavour != "generic":  # MAVSDK knows PX4's and ArduPilot's names only
            action.set_return_to_launch_altitude(12.0)
            assert action.get_return_to_launch_altitude() == pytest.approx(12.0)
            assert sim.link(lambda link: link.flight.settings.return_alt_mm) == pytest.approx(12000)

        # take-off altitude: a parameter on PX4 (MIS_TAKEOFF_ALT), kept by MAVSDK for the others
        action.set_takeoff_altitude(4.0)
        assert action.get_takeoff_altitude() == pytest.approx(4.0)
        if flavour == "px4":
            assert sim.probe(lambda v: v.takeoff_height_mm) == pytest.approx(4000)
            assert Param(drone).get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(4.0)

        # a mission with speeds (MAVSDK appends DO_CHANGE_SPEED after an item with one)
        items = [_item(12, 0, 5, speed_m_s=2.0), _item(12, 12, 6, speed_m_s=1.2, fly_through=True),
                 _item(0, 12, 5, radius_m=1.5)]
        if flavour == "ardupilot":
            items.insert(0, _item(0, 0, 0))  # ArduPilot's home slot: seq 0 is never flown
        mission.upload_mission(MissionPlan(items))
        downloaded = mission.download_mission().mission_items
        assert len(downloaded) == len(items) and all(_same(a, b) for a, b in zip(items, downloaded))
        stored = sim.link(lambda link: [(i.command, i.param2) for i in link.executor.items])
        assert (178, pytest.approx(2.0)) in stored and (178, pytest.approx(1.2)) in stored

        # arm, take off, start
        action.arm()
        assert wait_until(telemetry.armed, 5, what="armed")
        action.takeoff()
        wait_until(lambda: sim.probe(lambda v: v.phase is FlightPhase.FLYING), 30, what="take-off")
        assert sim.probe(lambda v: v.airframe.outputs()[2]) == pytest.approx(4000, abs=350)
        wait_until(telemetry.in_air, 5, what="in air")
        mission.start_mission()
        wait_until(lambda: telemetry.flight_mode() == FlightMode.MISSION, 5, what="mission mode")

        # the mission ends with the vehicle within the acceptance radius of the last waypoint
        wait_until(mission.is_mission_finished, 90, interval=0.05, what="mission finished")
        x, y, z = sim.probe(lambda v: v.airframe.outputs()[:3])
        last_x, last_y = 0.0, -12_000.0
        assert math.hypot(x - last_x, y - last_y) <= 1500
        assert z == pytest.approx(5000, abs=350)
        assert sim.link(lambda link: link.executor.state) == 5  # MISSION_STATE_COMPLETE
        progress = mission.mission_progress()
        assert progress.current == progress.total

        # land: on the ground, disarmed
        action.land()
        wait_until(lambda: telemetry.landed_state() == LandedState.ON_GROUND and not telemetry.armed(), 30,
                   what="landed")
        assert sim.probe(lambda v: v.phase) is FlightPhase.LANDED


def test_mavsdk_sees_a_clean_rejection_for_an_out_of_range_parameter(sdk):
    from mavsdk.plugins.param import ParamError

    with running(speedup=10) as sim:
        sdk.add_any_connection(f"udpout://127.0.0.1:{sim.port()}")
        drone = sdk.first_autopilot(15.0)
        assert drone is not None
        param = Param(drone)
        with pytest.raises(ParamError) as refused:
            param.set_param_float("HERO_CLIMB", 1e6)
        assert "VALUE_OUT_OF_RANGE" in str(refused.value), str(refused.value)  # not TIMEOUT: PARAM_ERROR reached it
        assert sim.probe(lambda v: v.guidance.climb_rate_mm_s) == pytest.approx(600.0)
        param.set_param_float("HERO_CLIMB", 0.9)
        assert sim.probe(lambda v: v.guidance.climb_rate_mm_s) == pytest.approx(900.0)


def test_mavsdk_finds_its_mission_and_parameters_after_a_restart_with_state(tmp_path):
    from protocol.mavlink.state_store import StateFile

    path = tmp_path / "vehicle.json"
    items = [_item(6, 0, 4, speed_m_s=1.5), _item(6, 6, 5)]

    def session(check):
        sim = SimThread(speedup=10)
        sim.transport.persist_to(StateFile(str(path)))
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            with sim:
                sdk.add_any_connection(f"udpout://127.0.0.1:{sim.port()}")
                drone = sdk.first_autopilot(15.0)
                assert drone is not None
                check(drone)
        finally:
            sdk.destroy()

    def write(drone):
        Mission(drone).upload_mission(MissionPlan(items))
        Param(drone).set_param_float("HERO_CLIMB", 0.8)

    def read(drone):
        downloaded = Mission(drone).download_mission().mission_items
        assert len(downloaded) == len(items) and all(_same(a, b) for a, b in zip(items, downloaded))
        assert Param(drone).get_param_float("HERO_CLIMB") == pytest.approx(0.8)

    session(write)
    assert path.exists()
    session(read)
