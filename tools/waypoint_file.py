"""QGC WPL 110 waypoint files (QGroundControl, MAVProxy ``wp save``) as the vehicle's waypoints.

::

    QGC WPL 110
    0  1  0  16  0  0  0  0  37.4106000  -6.0023000  12.0  1     <- item 0: home (not flown)
    1  0  3  22  0  0  0  0  0          0           5.0   1     <- take-off (the vehicle's own)
    2  0  3  16  0  0  0  0  37.4106899  -6.0023000  5.0   1     <- waypoint
    3  0  3  178 1  2.0 -1 0 0          0           0     1     <- DO_CHANGE_SPEED: 2 m/s from here

Columns: index, current, frame, command, param1..4, x (lat), y (lon), z (alt), autocontinue.
Flown: NAV_WAYPOINT (16) in a global frame -- relative altitude (3, 6) or above mean sea
level (0, 5: the home's altitude is subtracted) -- with param1 the hold (s), param2 the
acceptance radius (m, 0: the tolerance box), param4 the yaw (deg clockwise from North;
NaN keeps the heading), as the MAVLink front-end reads mission items; DO_CHANGE_SPEED
(178) sets the speed of the waypoints after it (param2, m/s). Item 0 is the home
(QGroundControl's and ArduPilot's convention) and NAV_TAKEOFF (22) is the vehicle's own
take-off: neither is a waypoint. Anything else is refused, naming the line.
"""

from __future__ import annotations

import math
from pathlib import Path

from model.units import Home, normalize_rad, rad_to_steps
from sitl.core.vehicle import Waypoint
from sitl.runtime.participant import UserError, read_user_text

__all__ = ["load_waypoint_file", "HEADER"]

HEADER = "QGC WPL 110"
_NAV_WAYPOINT, _NAV_TAKEOFF, _DO_CHANGE_SPEED = 16, 22, 178
_RELATIVE_FRAMES, _ABSOLUTE_FRAMES = (3, 6), (0, 5)


def load_waypoint_file(path: str | Path, home: Home) -> list[Waypoint]:
    """The waypoints of the QGC WPL file at ``path``, in ``home``'s model frame (UserError if malformed)."""
    path = Path(path)
    lines = read_user_text(path, "waypoint file", f"a {HEADER} mission").splitlines()
    if not lines or lines[0].strip() != HEADER:
        raise UserError(f"{path}: not a {HEADER} file (the first line must be {HEADER!r})")
    waypoints: list[Waypoint] = []
    speed_mm_s: float | None = None
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split()
        where = f"{path}:{number}"
        if len(fields) != 12:
            raise UserError(f"{where}: expected 12 columns, got {len(fields)}")
        try:
            index, frame, command = int(fields[0]), int(fields[2]), int(fields[3])
            p1, p2, p3, p4, x, y, z = (float(v) for v in fields[4:11])
        except ValueError:
            raise UserError(f"{where}: not a mission item (numbers expected): {line.strip()!r}") from None
        if index == 0 or command == _NAV_TAKEOFF:
            continue
        if command == _DO_CHANGE_SPEED:
            if not (math.isfinite(p2) and p2 > 0):
                raise UserError(f"{where}: DO_CHANGE_SPEED needs a speed > 0 m/s in param2, got {p2}")
            speed_mm_s = p2 * 1e3
            continue
        if command != _NAV_WAYPOINT:
            raise UserError(f"{where}: command {command} is not flown here (NAV_WAYPOINT 16, NAV_TAKEOFF 22, "
                            "DO_CHANGE_SPEED 178)")
        if frame in _RELATIVE_FRAMES:
            z_mm = z * 1e3
        elif frame in _ABSOLUTE_FRAMES:
            z_mm = (z - home.alt_m) * 1e3
        else:
            raise UserError(f"{where}: frame {frame} is not a global frame (0, 3, 5, 6)")
        if not all(math.isfinite(v) for v in (x, y, z, p1, p2)) or not (-90 <= x <= 90 and -180 <= y <= 180):
            raise UserError(f"{where}: latitude {x}, longitude {y}, altitude {z} is not a position")
        mx, my, _ = home.to_model(x, y, 0.0)
        heading = None if math.isnan(p4) else rad_to_steps(normalize_rad(-math.radians(p4)))
        waypoints.append(Waypoint(mx, my, z_mm, heading, speed_mm_s=speed_mm_s, hold_s=max(0.0, p1),
                                  acceptance_mm=p2 * 1e3 if p2 > 0 else None))
    if not waypoints:
        raise UserError(f"{path}: no NAV_WAYPOINT item to fly")
    return waypoints
