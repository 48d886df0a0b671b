"""The recording layout: entity paths, units, the helicopter drawing and the blueprint.

Everything that decides *where* a value goes in a Rerun recording lives here,
so the recorder, ``sitl-tools import-log``, ``sitl-tools plot`` and
``sitl-tools identify`` agree on one layout.

Timeline
    ``sim_time`` (duration, simulated seconds since start; exact multiples of
    the control period). The row at ``sim_time`` t is control step k = t / period (no
    second, ``step`` timeline: it would repeat this one at 4 bytes per row of every
    entity, ~15 % of a file; the reader's ``Column.step`` and ``Recording.steps`` give it).
    Row ``k`` holds the state *at the end* of step ``k`` and the inputs
    commanded *during* step ``k``; row 0 is the initial state, before the first
    step (its inputs are the airframe's initial command).

Time series (one row per control period, physical units; the contract). One entity per
quantity, its variables as that entity's series, in this order (:data:`SERIES`: name -> entity
and series; ``Recording.series(name)`` reads one back, from this layout or the one before it,
which had an entity per variable, ``/inputs/spc`` ... ``/outputs/Wr``):
    ``/inputs``             [spc, spx, spy, sph, sth], servo units
    ``/outputs/position``   [x, y, z], m, model frame: x North, y West, z Up
    ``/outputs/velocity``   [vx, vy, vz], m/s
    ``/outputs/attitude``   [Bx, By, Bz], rad (roll, pitch, yaw; yaw from North, counter-clockwise)
    ``/outputs/rates``      [Wx, Wy, Wz], rad/s
    ``/outputs/rotor``      [Wr], rpm
    Values are the airframe's true state, without the sensor noise the
    transports add to what they send. (Rerun's cost and a file's size go by entity-rows:
    six entities a period instead of eighteen make the file ~30 % smaller.)

Time series (this module's choice; one row per control period except where said: the ones
marked *held* are slow and sent on change only -- the first row, each change with the row
before it, so a plot draws steps, not ramps, and a batch's last row after HELD_REFRESH_STEPS
unchanged periods and at the end --, their value
at any period the last row's at or before it: ``Recording.held`` reads them back so)
    ``/reference/position``   [x, y, z] of the reference x^h, m (held)
    ``/reference/velocity``   [vx, vy, vz] of x^h, m/s (held)
    ``/reference/yaw``        Bz of x^h, rad (x^h's Bx, By, Wz are always 0 and Wr the hover rpm; held)
    ``/tracking/error``       [3D, horizontal, vertical] distance from the position to x^h, m;
                              NaN while the autopilot is idle (on the ground)
    ``/status/flags``         [flow control (1 = may send), hover, flying, armed, saturated], 0/1 (held)
    ``/status/buffer``        [queued, capacity]: waypoints in the DSP buffer and how many it holds
                              (both as the vehicle has them that step: capacity can be retuned; held)
    ``/status/health``        [faults, failsafe]: the health group's fault bits as a number
                              (``sitl.core.faults.HealthBit``: 1 GPS, 2 attitude sensor, ... 1024 crashed)
                              and its failsafe stage (0 none, 1 hover, 2 landing, 3 returning home; held)
    ``/estimate/position``    [x, y, z] the on-board estimator believes, m (beside ``/outputs``' truth)
    ``/estimate/velocity``    [vx, vy, vz] estimated, m/s, every ESTIMATE_EVERY_STEPS periods
    ``/estimate/attitude``    [Bx, By, Bz] estimated, rad, every ESTIMATE_EVERY_STEPS periods
    ``/estimate/error``       [3D, horizontal, vertical] distance from the estimated to the true position, m;
                              this and ``/tracking/error`` (derived from series recorded every period)
                              every ERROR_EVERY_STEPS periods
    ``/wind/true``            [x, y, z] the air velocity the helicopter flew in (model frame), m/s (held)
    ``/wind/estimate``        [x, y, z] the air velocity the estimator infers, m/s (NaN: it infers none),
                              every WIND_EVERY_STEPS periods (a slow filter's output)

3D scene (``/world``; view coordinates, on ``/``, FLU: x North = forward, y West = left, z Up; metres)
    ``/world/helicopter``          Transform3D each control period (translation, and the
                                   rotation Rz(Bz) Ry(By) Rx(Bx) as a quaternion)
    ``/world/helicopter/{fuselage,rotor,tail,skids,nose}``  static geometry in the body frame; each
                                   part's own Transform3D ``scale`` grows with the mission's extent
                                   (from 30 m on) so the attitude stays readable
    ``/world/trail``               LineStrips3D, one short strip per ~0.5 s of flight appended
                                   (shown with an infinite-past visible time range), TRAIL_COLOR
    ``/world/home``                static point at the origin, labelled with its coordinates
    ``/world/waypoints``           Points3D: one row per waypoint received, at that time, small
                                   markers (labels ``#seq`` on hover, not drawn: a mission of
                                   hundreds would bury the view); the blueprint shows the history
    ``/world/target``              Boxes3D: the active waypoint's tolerance box, labelled
                                   ``target #seq`` (empty: none)
    ``/world/estimate``            Points3D every WIND_EVERY_STEPS control periods: where the vehicle
                                   believes it is (ESTIMATE_COLOR; the history stays in view)
    ``/world/wind``                Arrows3D every WIND_EVERY_STEPS periods: the true air velocity at
                                   the helicopter (1 m of arrow per m/s), WIND_COLOR
    ``/world/wind_estimate``       Arrows3D, the same for the estimated wind, from the estimated
                                   position, WIND_ESTIMATE_COLOR (empty when the estimator infers none)
    A fleet puts each vehicle's whole tree under :func:`vehicle_root` (``/vehicles/<id>``) and draws
    it in ``VEHICLE_COLORS[k]``. The blueprint's 3D view shows every spatial entity of the recording.

Events (TextLog with levels)
    ``/events/vehicle``     the vehicle's events: waypoints accepted / started / reached /
                            cleared, phase changes, hover, flow control, arming, errors
    ``/events/faults``      failures injected and cleared, failsafes engaged and ended, the crash,
                            wind changes and gusts (WARN, ERROR/CRITICAL, INFO)
    ``/events/<source>``    what a transport or tool reports through
                            :meth:`sitl.runtime.recording.Recorder.log_event` (``dsp``, ``mavlink``, ...)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import INPUT_NAMES, OUTPUT_NAMES

__all__ = [
    "TIMELINE", "INPUTS", "OUTPUT_POSITION", "OUTPUT_VELOCITY", "OUTPUT_ATTITUDE", "OUTPUT_RATES", "OUTPUT_ROTOR",
    "OUTPUT_GROUPS", "SERIES_GROUPS", "SERIES", "UNITS", "LEGACY_SERIES_PATHS",
    "REFERENCE_POSITION", "REFERENCE_VELOCITY", "REFERENCE_YAW", "TRACKING_ERROR",
    "STATUS_FLAGS", "STATUS_BUFFER", "FLAG_NAMES", "BUFFER_NAMES", "TRACKING_NAMES",
    "WORLD", "HELICOPTER", "TRAIL", "HOME", "WAYPOINTS", "TARGET", "EVENTS",
    "event_path", "quaternions", "log_static", "blueprint", "APPLICATION_ID",
    "INPUT_LABELS", "TRAIL_COLOR", "VEHICLE_COLORS", "WIND", "ESTIMATE", "FAULTS", "vehicle_root",
    "SceneFrame", "helicopter_scale", "series_label", "WIND_ESTIMATE", "STATUS_HEALTH", "HEALTH_NAMES", "ESTIMATE_POSITION",
    "ESTIMATE_VELOCITY", "ESTIMATE_ATTITUDE", "ESTIMATE_ERROR", "WIND_TRUE", "WIND_ESTIMATED", "WIND_EVERY_STEPS",
    "HELD_PATHS", "ERROR_EVERY_STEPS", "HELD_REFRESH_STEPS", "ESTIMATE_EVERY_STEPS",
]

APPLICATION_ID = "hero-sitl"

TIMELINE = "sim_time"

INPUTS = "/inputs"
"""The five inputs: one entity, its series in INPUT_NAMES order."""
INPUT_LABELS = {"spc": "collective", "spx": "cyclic x", "spy": "cyclic y", "sph": "tail rotor", "sth": "throttle"}
"""What each of the five inputs is, for legends and axis labels."""
OUTPUT_POSITION, OUTPUT_VELOCITY = "/outputs/position", "/outputs/velocity"
OUTPUT_ATTITUDE, OUTPUT_RATES, OUTPUT_ROTOR = "/outputs/attitude", "/outputs/rates", "/outputs/rotor"
OUTPUT_GROUPS = {
    OUTPUT_POSITION: ("x", "y", "z"),
    OUTPUT_VELOCITY: ("vx", "vy", "vz"),
    OUTPUT_ATTITUDE: ("Bx", "By", "Bz"),
    OUTPUT_RATES: ("Wx", "Wy", "Wz"),
    OUTPUT_ROTOR: ("Wr",),
}
"""The 13 outputs (OUTPUT_NAMES order), by quantity: entity -> its series."""
SERIES_GROUPS = {INPUTS: INPUT_NAMES, **OUTPUT_GROUPS}
"""Entity -> the contract's variables it holds, as its series in this order."""
SERIES = {name: (path, k) for path, names in SERIES_GROUPS.items() for k, name in enumerate(names)}
"""Variable name -> (entity path, index of its series), for the 18 series of the contract."""
LEGACY_SERIES_PATHS = {**{name: f"/inputs/{name}" for name in INPUT_NAMES},
                       **{name: f"/outputs/{name}" for name in OUTPUT_NAMES}}
"""Where the layout before this one kept each variable (an entity of its own), for reading old files."""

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
STATUS_HEALTH = "/status/health"
HEALTH_NAMES = ("faults (health bits)", "failsafe stage")
ESTIMATE_POSITION = "/estimate/position"
ESTIMATE_VELOCITY = "/estimate/velocity"
ESTIMATE_ATTITUDE = "/estimate/attitude"
ESTIMATE_ERROR = "/estimate/error"
WIND_TRUE = "/wind/true"
WIND_ESTIMATED = "/wind/estimate"
HELD_PATHS = (REFERENCE_POSITION, REFERENCE_VELOCITY, REFERENCE_YAW, STATUS_FLAGS, STATUS_BUFFER, STATUS_HEALTH,
              WIND_TRUE)
"""The slow series, sent on change only (see the module's docstring)."""
HELD_REFRESH_STEPS = 200
"""A held series unchanged this many periods (10 s at 50 ms) is sent again at the next batch's end."""
ESTIMATE_EVERY_STEPS = 2
"""The estimated velocity and attitude are recorded at the periods that are multiples of this (10 Hz at
50 ms); the estimated position every period, beside the truth."""
ERROR_EVERY_STEPS = 5
"""The tracking and estimate errors are recorded at the control periods that are multiples of this
(4 Hz at 50 ms: they are differences of series recorded every period, for a person to read)."""

WORLD = "/world"
HELICOPTER = "/world/helicopter"
HELICOPTER_PARTS = ("fuselage", "rotor", "tail", "skids", "nose")
TRAIL = "/world/trail"
HOME = "/world/home"
WAYPOINTS = "/world/waypoints"
TARGET = "/world/target"
WIND = "/world/wind"
ESTIMATE = "/world/estimate"
WIND_ESTIMATE = "/world/wind_estimate"
WIND_EVERY_STEPS = 10
"""The estimate's point and the wind arrows are drawn at the control periods that are multiples of this."""
EVENTS = "/events"
FAULTS = "/events/faults"

TRAIL_COLOR = (230, 40, 200)
"""The trail's colour (a magenta no other part of the layout or the viewer's UI uses)."""
VEHICLE_COLORS = ((230, 40, 200), (20, 190, 230), (250, 170, 20), (120, 220, 60), (240, 80, 60),
                  (160, 120, 255), (250, 230, 60), (40, 220, 170))
"""One colour per vehicle of a fleet (the first is the single vehicle's trail colour)."""
WAYPOINT_COLOR = (250, 140, 20)
TARGET_COLOR = (250, 60, 60)
ESTIMATE_COLOR = (20, 190, 230)
WIND_COLOR = (90, 160, 255)
WIND_ESTIMATE_COLOR = (255, 200, 40)
_UI = -1.0
"""Radii below 0 are screen sizes in UI points (Rerun's convention): markers stay small at any zoom."""


def vehicle_root(vehicle_id: int | None) -> str:
    """Where a vehicle's entities live: ``""`` for the single vehicle, ``/vehicles/<id>`` in a fleet."""
    return "" if vehicle_id is None else f"/vehicles/{int(vehicle_id)}"


@dataclass(frozen=True)
class SceneFrame:
    """The box (m, model frame) the 3D view opens on: home, the take-off column and the mission."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    MIN_SIZE_M = 8.0

    @classmethod
    def around(cls, points, margin: float = 0.15) -> "SceneFrame":
        """The bounding box of ``points`` (N, 3) m, always including home, grown by ``margin``."""
        p = np.vstack([np.zeros((1, 3)), np.asarray(points, dtype=np.float64).reshape(-1, 3)])
        lo, hi = p.min(axis=0), p.max(axis=0)
        pad = margin * max(float(np.max(hi - lo)), cls.MIN_SIZE_M)
        return cls(tuple(float(v) for v in lo - pad), tuple(float(v) for v in hi + pad))

    def covers(self, point) -> bool:
        return all(lo <= v <= hi for lo, v, hi in zip(self.lo, point, self.hi))

    @property
    def size_m(self) -> float:
        return max(max(h - l for l, h in zip(self.lo, self.hi)), self.MIN_SIZE_M)

    def eye(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(eye position, look target): from the south, above, the whole box in view, North up-screen."""
        cx, cy, cz = ((l + h) / 2 for l, h in zip(self.lo, self.hi))
        s = self.size_m
        return (cx - 0.8 * s, cy - 0.3 * s, cz + 0.6 * s), (cx, cy, cz)


def helicopter_scale(frame: SceneFrame) -> float:
    """How much larger than life the helicopter is drawn (1 up to a 30 m scene, then with it)."""
    return max(1.0, frame.size_m / 30.0)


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


def series_label(name: str) -> str:
    """The legend entry of one of the contract's variables: ``"cyclic x spx (servo units)"``, ``"x (m)"``."""
    what = f"{INPUT_LABELS[name]} {name}" if name in INPUT_LABELS else name
    return f"{what} ({UNITS[name]})"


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

    rec.log("/", rr.ViewCoordinates.FLU, static=True)  # the 3D view's space is the root (fleets beside /world)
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
    rec.log(TRAIL, rr.LineStrips3D.from_fields(colors=[TRAIL_COLOR], radii=[2.0 * _UI]), static=True)
    rec.log(WAYPOINTS, rr.Points3D.from_fields(colors=[WAYPOINT_COLOR], radii=[3.0 * _UI], show_labels=False),
            static=True)
    rec.log(TARGET, rr.Boxes3D.from_fields(colors=[TARGET_COLOR], radii=[1.5 * _UI], show_labels=True),
            static=True)
    rec.log(ESTIMATE, rr.Points3D.from_fields(colors=[ESTIMATE_COLOR], radii=[2.0 * _UI]), static=True)
    rec.log(WIND, rr.Arrows3D.from_fields(colors=[WIND_COLOR], radii=[1.5 * _UI]), static=True)
    rec.log(WIND_ESTIMATE, rr.Arrows3D.from_fields(colors=[WIND_ESTIMATE_COLOR], radii=[1.5 * _UI]), static=True)
    label = "home"
    if home is not None:
        label = f"home {home.lat_deg:.7f}, {home.lon_deg:.7f}, {home.alt_m:g} m"
    rec.log(HOME, rr.Points3D([[0.0, 0.0, 0.0]], radii=5.0 * _UI, colors=[(20, 180, 60)], labels=[label]),
            static=True)
    for path, names in SERIES_GROUPS.items():
        rec.log(path, rr.SeriesLines(names=[series_label(n) for n in names], colors=[_COLORS[n] for n in names]),
                static=True)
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
    rec.log(STATUS_HEALTH, rr.SeriesLines(names=list(HEALTH_NAMES), colors=[(214, 39, 40), (148, 103, 189)]),
            static=True)
    xyz = [(31, 119, 180, 160), (255, 127, 14, 160), (44, 160, 44, 160)]
    for path, names in ((ESTIMATE_POSITION, ["x est (m)", "y est (m)", "z est (m)"]),
                        (ESTIMATE_VELOCITY, ["vx est (m/s)", "vy est (m/s)", "vz est (m/s)"]),
                        (ESTIMATE_ATTITUDE, ["Bx est (rad)", "By est (rad)", "Bz est (rad)"]),
                        (WIND_TRUE, ["wind x (m/s)", "wind y (m/s)", "wind z (m/s)"])):
        rec.log(path, rr.SeriesLines(names=names, colors=xyz, widths=1.0), static=True)
    rec.log(WIND_ESTIMATED, rr.SeriesLines(names=["wind x est (m/s)", "wind y est (m/s)", "wind z est (m/s)"],
                                           colors=[(31, 119, 180, 100), (255, 127, 14, 100), (44, 160, 44, 100)],
                                           widths=2.0), static=True)
    rec.log(ESTIMATE_ERROR, rr.SeriesLines(names=[f"estimate {n} (m)" for n in TRACKING_NAMES],
                                           colors=[(214, 39, 40), (31, 119, 180), (44, 160, 44)]), static=True)


def blueprint(frame: SceneFrame | None = None):
    """The viewer layout, like the source's figures: the 3D view (opened on ``frame``: from the
    south, above, the whole mission in view) over the events, beside inputs and positions,
    and attitudes, velocities, rates, rotor speed, tracking and status in tabs (room for every
    legend entry). The ``sim_time``
    timeline is active and follows the data (a finished file opens at its end: every plot full)."""
    import rerun.blueprint as rrb

    frame = frame or SceneFrame.around(np.zeros((0, 3)))

    def series(name, paths, legend=rrb.Corner2D.RightTop):
        return rrb.TimeSeriesView(name=name, origin="/", contents=[f"+ {p}" for p in paths],
                                  plot_legend=rrb.PlotLegend(legend, visible=True))

    history = rrb.VisibleTimeRanges([rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())])
    eye, target = frame.eye()
    scene = rrb.Spatial3DView(
        name="Flight (x North, y West, z Up; m)", origin="/",
        contents=["+ /world/**", "+ /vehicles/**"],
        overrides={TRAIL: history, WAYPOINTS: history, ESTIMATE: history},
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=eye, look_target=target,
                                       eye_up=(0.0, 0.0, 1.0)),
        line_grid=rrb.LineGrid3D(visible=True, spacing=_grid_spacing(frame.size_m)))
    left = rrb.Vertical(scene, rrb.TextLogView(name="Events", origin=EVENTS), row_shares=[3, 1])
    right = rrb.Vertical(
        series("Inputs (servo units)", [INPUTS], rrb.Corner2D.LeftTop),
        series("Positions (m)", [OUTPUT_POSITION, REFERENCE_POSITION, ESTIMATE_POSITION]),
        rrb.Tabs(
            series("Attitudes (rad)", [OUTPUT_ATTITUDE, REFERENCE_YAW, ESTIMATE_ATTITUDE]),
            series("Velocities (m/s)", [OUTPUT_VELOCITY, REFERENCE_VELOCITY, ESTIMATE_VELOCITY]),
            series("Angular rates (rad/s)", [OUTPUT_RATES]),
            series("Rotor (rpm)", [OUTPUT_ROTOR]),
            series("Tracking error (m)", [TRACKING_ERROR]),
            series("Estimate error (m)", [ESTIMATE_ERROR]),
            series("Wind (m/s)", [WIND_TRUE, WIND_ESTIMATED]),
            series("Status", [STATUS_FLAGS, STATUS_BUFFER, STATUS_HEALTH]),
        ),
    )
    # the side panels (blueprint tree, selection) start collapsed: the views get the room
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[1.1, 1]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed"))


def _grid_spacing(size_m: float) -> float:
    """A round grid spacing giving about ten lines across the scene."""
    raw = size_m / 10.0
    base = 10.0 ** math.floor(math.log10(raw))
    return next(m * base for m in (1.0, 2.0, 5.0, 10.0) if m * base >= raw)
