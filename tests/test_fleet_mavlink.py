"""``sitl --count N --transport mavlink``: one ground-station port with system ids 1..N, and
``udpin:`` on PORT+k flown by MAVSDK (three vehicles, three missions at once). Real process, real sockets."""

from __future__ import annotations

import math
import subprocess

import pytest

from fleet_support import SITL, Process, free_udp_ports
from mavlink_support import Gcs, wait_until
from model.units import Home
from sitl.runtime.config import DEFAULT_HOME, FleetSettings
from sitl.runtime.fleet import fleet_homes

NAN = float("nan")


def test_one_ground_station_port_sees_every_system_id():
    gcs = Gcs.listening()
    proc = Process([*SITL, "--count", "3", "--transport", "mavlink", f"udp:127.0.0.1:{gcs.port}",
                    "--speedup", "1"], stdin=subprocess.DEVNULL)
    try:
        seen: dict[int, object] = {}

        def three_ids():
            msg = gcs.recv(["HEARTBEAT", "GLOBAL_POSITION_INT"], timeout=0.5)
            if msg is not None and msg.get_type() == "GLOBAL_POSITION_INT":
                seen[msg.get_srcSystem()] = msg
            return len(seen) == 3

        wait_until(three_ids, 20, interval=0, what="GLOBAL_POSITION_INT from three system ids")
        assert sorted(seen) == [1, 2, 3]
        # each reports its own home: 10 m apart towards the East
        homes = fleet_homes(FleetSettings(count=3), Home(*DEFAULT_HOME))
        for sysid, msg in seen.items():
            assert msg.lat == round(homes[sysid - 1].lat_deg * 1e7)
            assert abs(msg.lon - homes[sysid - 1].lon_deg * 1e7) <= 1
    finally:
        proc.kill()
        gcs.close()


mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK (pip install 'hero-sitl[test]') is not installed")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402


def _item(home: Home, north_m, east_m, alt_m):
    lat, lon = home.to_geographic(north_m * 1e3, -east_m * 1e3)
    return MissionItem(lat, lon, alt_m, 2.0, False, NAN, NAN, MissionItem.CameraAction.NONE, NAN, NAN,
                       1.0, NAN, NAN, MissionItem.VehicleAction.NONE)


def test_mavsdk_flies_three_vehicles_with_three_missions_at_once():
    base = free_udp_ports(3)
    proc = Process([*SITL, "--count", "3", "--spacing", "15", "--transport", "mavlink",
                    f"udpin:127.0.0.1:{base}", "--speedup", "10"], stdin=subprocess.DEVNULL)
    sdks = []
    try:
        proc.wait_lines("err", r"HERO fleet of 3", 1)
        homes = fleet_homes(FleetSettings(count=3, spacing_m=15.0), Home(*DEFAULT_HOME))
        # three different missions, each around its own home
        plans = [[(8, 0, 4)], [(0, 6, 5), (6, 6, 5)], [(-6, 0, 3), (-6, 4, 3), (0, 4, 3)]]
        drones = []
        for k in range(3):
            sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            sdks.append(sdk)
            sdk.add_any_connection(f"udpout://127.0.0.1:{base + k}")
            drone = sdk.first_autopilot(15.0)
            assert drone is not None and drone.is_connected()
            telemetry, action, mission = Telemetry(drone), Action(drone), Mission(drone)
            wait_until(lambda t=telemetry: t.health_all_ok(), 15, what=f"vehicle {k + 1} healthy")
            pos = telemetry.position()
            assert pos.latitude_deg == pytest.approx(homes[k].lat_deg, abs=1e-6)
            assert pos.longitude_deg == pytest.approx(homes[k].lon_deg, abs=1e-6)
            mission.upload_mission(MissionPlan([_item(homes[k], *p) for p in plans[k]]))
            drones.append((telemetry, action, mission))
        for telemetry, action, mission in drones:
            action.arm()
            action.takeoff()
        for telemetry, action, mission in drones:
            wait_until(telemetry.in_air, 30, what="in air")
        for telemetry, action, mission in drones:
            mission.start_mission()
        for k, (telemetry, action, mission) in enumerate(drones):
            wait_until(mission.is_mission_finished, 90, interval=0.05, what=f"mission {k + 1} finished")
            north, east, alt = plans[k][-1]
            pos = telemetry.position()
            x, y, _ = homes[k].to_model(pos.latitude_deg, pos.longitude_deg, 0.0)
            assert math.hypot(x - north * 1e3, y + east * 1e3) <= 1500
            assert pos.relative_altitude_m == pytest.approx(alt, abs=0.5)
    finally:
        for sdk in sdks:
            sdk.destroy()
        proc.kill()
