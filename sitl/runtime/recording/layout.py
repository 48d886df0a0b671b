"""The recording layout: entity paths, units, the helicopter drawing and the blueprint.

Everything that decides *where* a value goes in a Rerun recording lives here,
so the recorder, ``sitl-tools import-log``, ``sitl-tools plot`` and
``sitl-tools identify`` agree on one layout.

Timelines
    ``sim_time`` (duration, simulated seconds since start; exact multiples of
    the control period) and ``step`` (sequence, the control-period index).
    Row ``k`` holds the state *at the end* of step ``k`` and the inputs
    commanded *during* step ``k``; row 0 is the initial state, before the first
    step (its inputs are the airframe's initial command).

Time series (one row per control period, physical units; the contract)
    ``/inputs/{spc,spx,spy,sph,sth}``  servo units
    ``/outputs/{x,y,z}``               m, model frame: x North, y West, z Up
    ``/outputs/{vx,vy,vz}``            m/s
    ``/outputs/{Bx,By,Bz}``            rad (roll, pitch, yaw; yaw from North, counter-clockwise)
    ``/outputs/{Wx,Wy,Wz}``            rad/s
    ``/outputs/Wr``                    rpm
    Values are the airframe's true state, without the sensor noise the
    transports add to what they send.

Time series (one row per control period; this module's choice)
    ``/reference/position``   [x, y, z] of the reference x^h, m
    ``/reference/velocity``   [vx, vy, vz] of x^h, m/s
    ``/reference/yaw``        Bz of x^h, rad (x^h's Bx, By, Wz are always 0 and Wr the hover rpm)
    ``/tracking/error``       [3D, horizontal, vertical] distance from the position to x^h, m;
                              NaN while the autopilot is idle (on the ground)
    ``/status/flags``         [flow control (1 = may send), hover, flying, armed, saturated], 0/1
    ``/status/buffer``        [queued, capacity]: waypoints in the DSP buffer and how many it holds
                              (both as the vehicle has them that step: capacity can be retuned)

3D scene (``/world``, view coordinates FLU: x North = forward, y West = left, z Up; metres)
    ``/world/helicopter``          Transform3D each control period (translation, and the
                                   rotation Rz(Bz) Ry(By) Rx(Bx) as a quaternion)
    ``/world/helicopter/{fuselage,rotor,tail,skids,nose}``  static geometry in the body frame
    ``/world/trail``               LineStrips3D, one short strip per ~0.5 s of flight appended
                                   (shown with an infinite-past visible time range)
    ``/world/home``                static point at the origin, labelled with its coordinates
    ``/world/waypoints``           Points3D: one row per waypoint received, at that time (labels
                                   ``#seq``); the blueprint shows the whole history
    ``/world/target``              Boxes3D: the active waypoint's tolerance box (empty: none)

Events (TextLog with levels)
    ``/events/vehicle``     the vehicle's events: waypoints accepted / started / reached /
                            cleared, phase changes, hover, flow control, arming, errors
    ``/events/<source>``    what a transport or tool reports through
                            :meth:`sitl.runtime.recording.Recorder.log_event` (``dsp``, ``mavlink``, ...)
"""

from __future__ import annotations

import math

import numpy as np

from model.params import INPUT_NAMES, OUTPUT_NAMES

__all__ = [
    "TIMELINE", "STEP_TIMELINE", "INPUT_PATHS", "OUTPUT_PATHS", "SERIES_PATHS", "UNITS",
    "REFERENCE_POSITION", "REFERENCE_VELOCITY", "REFERENCE_YAW", "TRACKING_ERROR",
    "STATUS_FLAGS", "STATUS_BUFFER", "FLAG_NAMES", "BUFFER_NAMES", "TRACKING_NAMES",
    "WORLD", "HELICOPTER", "TRAIL", "HOME", "WAYPOINTS", "TARGET", "EVENTS",
    "event_path", "quaternions", "log_static", "blueprint", "APPLICATION_ID",
]

APPLICATION_ID = "hero-sitl"

TIMELINE = "sim_time"
STEP_TIMELINE = "step"

INPUT_PATHS = {name: f"/inputs/{name}" for name in INPUT_NAMES}
OUTPUT_PATHS = {name: f"/outputs/{name}" for name in OUTPUT_NAMES}
SERIES_PATHS = {**INPUT_PATHS, **OUTPUT_PATHS}
"""Variable name -> entity path, for the 18 series of the contract."""

UNITS = {
    **{name: "servo units" for name in INPUT_NAMES},
    "x": "m", "y": "m", "z": "m", "vx": "m/s", "vy": "m/s", "vz": "m/s",
    "Bx": "rad", "By": "rad", "Bz": "rad", "Wx": "rad/s", "Wy": "rad/s", "Wz": "rad/s", "Wr": "rpm",
}

REFERENCE_POSITION = "/reference/position"
REFERENCE_VELOCITY = "/reference/velocity"
REFERENCE_YAW = "/reference/yaw"
TRACKING_ERROR = "/tracking/error"
TRACKING_NAMES = ("error 3D", "error horizontal", "error vertical")
STATUS_FLAGS = "/status/flags"
FLAG_NAMES = ("flow control", "hover", "flying", "armed", "saturated")
STATUS_BUFFER = "/status/buffer"
BUFFER_NAMES = ("buffer queued (waypoints)", "buffer capacity (waypoints)")

WORLD = "/world"
HELICOPTER = "/world/helicopter"
TRAIL = "/world/trail"
HOME = "/world/home"
WAYPOINTS = "/world/waypoints"
TARGET = "/world/target"
EVENTS = "/events"


def event_path(source: str) -> str:
    """The TextLog entity of an event source (``vehicle``, ``dsp``, ``mavlink``, ...)."""
    clean = "".join(c if c.isalnum() or c in "_-" else "_" for c in source.strip()) or "other"
    return f"{EVENTS}/{clean}"


_COLORS = {
    "spc": (31, 119, 180), "spx": (255, 127, 14), "spy": (44, 160, 44), "sph": (214, 39, 40),
    "sth": (148, 103, 189),
    "x": (31, 119, 180), "y": (255, 127, 14), "z": (44, 160, 44),
    "vx": (31, 119, 180), "vy": (255, 127, 14), "vz": (44, 160, 44),
    "Bx": (31, 119, 180), "By": (255, 127, 14), "Bz": (44, 160, 44),
    "Wx": (31, 119, 180), "Wy": (255, 127, 14), "Wz": (44, 160, 44),
    "Wr": (214, 39, 40),
}


def quaternions(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Quaternions (N x 4, x y z w) of R = Rz(yaw) Ry(pitch) Rx(roll), angles in rad.

    In the model frame (x North, y West, z Up) a positive pitch ``By`` tilts
    the nose down (the model accelerates forwards) and a positive roll ``Bx``
    lowers the right side (it accelerates towards -y, the right).
    """
    hr, hp, hy = 0.5 * np.asarray(roll), 0.5 * np.asarray(pitch), 0.5 * np.asarray(yaw)
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    return np.stack([
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ], axis=-1)


def _circle(center, radius, axis: str, n: int = 24) -> list[list[float]]:
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    c, s = radius * np.cos(a), radius * np.sin(a)
    cx, cy, cz = center
    if axis == "z":
        pts = np.stack([cx + c, cy + s, np.full_like(a, cz)], axis=1)
    else:  # a disc in the x-z plane (the tail rotor)
        pts = np.stack([cx + c, np.full_like(a, cy), cz + s], axis=1)
    return pts.tolist()


def log_static(rec, *, home=None, rotor_radius_m: float = 0.9) -> None:
    """The static part of the layout: view coordinates, helicopter drawing, home, series styles."""
    import rerun as rr

    rec.log(WORLD, rr.ViewCoordinates.FLU, static=True)
    # A MARVIN-sized helicopter (rotor 1.8 m), drawn in its body frame.
    rec.log(f"{HELICOPTER}/fuselage", rr.Ellipsoids3D(
        centers=[[0.05, 0.0, 0.0]], half_sizes=[[0.45, 0.16, 0.2]], colors=[(230, 180, 40)],
        fill_mode="Solid"), static=True)
    rec.log(f"{HELICOPTER}/rotor", rr.Ellipsoids3D(
        centers=[[0.0, 0.0, 0.33]], half_sizes=[[rotor_radius_m, rotor_radius_m, 0.01]],
        colors=[(120, 120, 120, 90)], fill_mode="Solid"), static=True)
    rec.log(f"{HELICOPTER}/tail", rr.LineStrips3D(
        [[[-0.3, 0.0, 0.05], [-1.15, 0.0, 0.12]],          # boom
         [[-0.0, 0.0, 0.2], [0.0, 0.0, 0.33]],             # mast
         [[-1.05, 0.0, 0.1], [-1.2, 0.0, 0.35]],            # fin
         _circle((-1.15, 0.04, 0.15), 0.14, "y")],          # tail rotor
        radii=[0.025, 0.02, 0.02, 0.01], colors=[(230, 180, 40), (90, 90, 90), (230, 180, 40), (90, 90, 90)]),
        static=True)
    rec.log(f"{HELICOPTER}/skids", rr.LineStrips3D(
        [[[-0.35, 0.22, -0.32], [0.4, 0.22, -0.32]], [[-0.35, -0.22, -0.32], [0.4, -0.22, -0.32]],
         [[0.0, 0.22, -0.32], [0.0, 0.12, -0.15]], [[0.0, -0.22, -0.32], [0.0, -0.12, -0.15]]],
        radii=0.015, colors=[(60, 60, 60)]), static=True)
    rec.log(f"{HELICOPTER}/nose", rr.Arrows3D(
        origins=[[0.5, 0.0, 0.0]], vectors=[[0.5, 0.0, 0.0]], colors=[(220, 30, 30)], radii=0.03),
        static=True)
    rec.log(TRAIL, rr.LineStrips3D.from_fields(colors=[(40, 140, 255)], radii=[0.03]), static=True)
    label = "home"
    if home is not None:
        label = f"home {home.lat_deg:.7f}, {home.lon_deg:.7f}, {home.alt_m:g} m"
    rec.log(HOME, rr.Points3D([[0.0, 0.0, 0.0]], radii=0.15, colors=[(20, 180, 60)], labels=[label]),
            static=True)
    for name, path in SERIES_PATHS.items():
        rec.log(path, rr.SeriesLines(names=f"{name} ({UNITS[name]})", colors=[_COLORS[name]]), static=True)
    rec.log(REFERENCE_POSITION, rr.SeriesLines(names=["x^h (m)", "y^h (m)", "z^h (m)"],
                                               colors=[(31, 119, 180, 140), (255, 127, 14, 140),
                                                       (44, 160, 44, 140)], widths=1.0), static=True)
    rec.log(REFERENCE_VELOCITY, rr.SeriesLines(names=["vx^h (m/s)", "vy^h (m/s)", "vz^h (m/s)"],
                                               colors=[(31, 119, 180, 140), (255, 127, 14, 140),
                                                       (44, 160, 44, 140)], widths=1.0), static=True)
    rec.log(REFERENCE_YAW, rr.SeriesLines(names="Bz^h (rad)", colors=[(44, 160, 44, 140)], widths=1.0),
            static=True)
    rec.log(TRACKING_ERROR, rr.SeriesLines(names=[f"{n} (m)" for n in TRACKING_NAMES],
                                           colors=[(214, 39, 40), (31, 119, 180), (44, 160, 44)]),
            static=True)
    rec.log(STATUS_FLAGS, rr.SeriesLines(names=list(FLAG_NAMES),
                                         colors=[(31, 119, 180), (255, 127, 14), (44, 160, 44),
                                                 (148, 103, 189), (214, 39, 40)]), static=True)
    rec.log(STATUS_BUFFER, rr.SeriesLines(names=list(BUFFER_NAMES), colors=[(140, 86, 75), (127, 127, 127)]),
            static=True)


def blueprint():
    """The viewer layout, like the source's figures: the 3D view beside inputs, positions,
    attitudes and rotor speed; velocities, rates, tracking and status in tabs; the events below."""
    import rerun.blueprint as rrb

    def series(name, paths):
        return rrb.TimeSeriesView(name=name, origin="/", contents=[f"+ {p}" for p in paths])

    trail_history = rrb.VisibleTimeRanges([rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()),
        rrb.VisibleTimeRange(
        STEP_TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())])
    scene = rrb.Spatial3DView(name="Flight (x North, y West, z Up; m)", origin=WORLD,
                              overrides={TRAIL: trail_history, WAYPOINTS: trail_history})
    left = rrb.Vertical(scene, rrb.TextLogView(name="Events", origin=EVENTS), row_shares=[3, 1])
    right = rrb.Vertical(
        series("Inputs (servo units)", INPUT_PATHS.values()),
        series("Positions (m)", [OUTPUT_PATHS[n] for n in ("x", "y", "z")] + [REFERENCE_POSITION]),
        series("Attitudes (rad)", [OUTPUT_PATHS[n] for n in ("Bx", "By", "Bz")] + [REFERENCE_YAW]),
        series("Rotor (rpm)", [OUTPUT_PATHS["Wr"]]),
        rrb.Tabs(
            series("Velocities (m/s)", [OUTPUT_PATHS[n] for n in ("vx", "vy", "vz")] + [REFERENCE_VELOCITY]),
            series("Angular rates (rad/s)", [OUTPUT_PATHS[n] for n in ("Wx", "Wy", "Wz")]),
            series("Tracking error (m)", [TRACKING_ERROR]),
            series("Status", [STATUS_FLAGS, STATUS_BUFFER]),
        ),
    )
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1, 1]), collapse_panels=False)
