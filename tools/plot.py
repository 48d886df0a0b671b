"""``sitl-tools plot FILE.rrd``: PNG figures of a recorded flight (the source's intLog.m).

Every recorded time series against time (inputs, positions, velocities,
attitudes, angular rates, rotor, reference and tracking, status, and any other
series the file holds), a ground track with the altitude, and with
``--animate out.gif`` an animation of the flight (top view and altitude).
``--decimate P`` is the source's ``sesgo``: each instant is dropped with
probability P (0..1, uniformly at random, ``--seed`` for the draw), the same
instants for every variable, so long logs plot fast. Matplotlib runs on the
Agg backend: no window ever opens.

Long recordings plot in bounded memory: only the time series and the
waypoints are read (not the 3D trail, poses or events), each series is held
as one array, and a series longer than :data:`MAX_POINTS` is drawn through its
min/max envelope (every peak kept), so an 8-hour flight plots in well under a
gigabyte. A recording that ends abruptly (the simulator was killed) is
plotted as far as it goes, and the command says so.
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

import numpy as np

from sitl.runtime.participant import UserError
from sitl.runtime.recording import layout as L
from sitl.runtime.recording.layout import FLAG_NAMES, INPUT_LABELS

__all__ = ["add_arguments", "run", "plot_recording", "decimation_mask", "envelope", "fleet_roots", "FIGURES",
           "MAX_POINTS"]

MAX_POINTS = 20_000
"""A series with more points than this is drawn through its min/max envelope."""
MAX_WAYPOINT_LABELS = 24
"""The ground track labels at most about this many waypoints (the first, the last, evenly between)."""
DPI_RANGE = (20, 600)
"""--dpi's bounds: below, text is unreadable; above, a figure is hundreds of MB of pixels."""

FIGURES = {
    "inputs": ("Inputs", [(n, f"{n} ({INPUT_LABELS[n]})") for n in INPUT_LABELS], "servo units"),
    "positions": ("Positions", [("x", "x"), ("y", "y"), ("z", "z")], "m"),
    "velocities": ("Velocities", [("vx", "vx"), ("vy", "vy"), ("vz", "vz")], "m/s"),
    "attitudes": ("Attitudes", [("Bx", "Bx (roll)"), ("By", "By (pitch)"), ("Bz", "Bz (yaw)")], "rad"),
    "rates": ("Angular rates", [("Wx", "Wx"), ("Wy", "Wy"), ("Wz", "Wz")], "rad/s"),
    "rotor": ("Rotor speed", [("Wr", "Wr")], "rpm"),
}
"""Figure name -> (title, [(variable of the contract, label)], unit): one subplot per variable."""

_REFERENCE_OVERLAY = {"x": ("/reference/position", 0, "x^h"),
                      "y": ("/reference/position", 1, "y^h"),
                      "z": ("/reference/position", 2, "z^h"),
                      "vx": ("/reference/velocity", 0, "vx^h"),
                      "vy": ("/reference/velocity", 1, "vy^h"),
                      "vz": ("/reference/velocity", 2, "vz^h"),
                      "Bz": ("/reference/yaw", None, "Bz^h")}
"""Output -> (reference entity, column, the reference's name) drawn dashed on its panel."""


def envelope(n: int, values: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of at most ~``max_points`` of ``n`` samples keeping each bucket's min and max
    (of every column of ``values``), in order: the drawn line keeps every peak."""
    if n <= max_points:
        return np.arange(n)
    v = np.asarray(values, dtype=np.float64).reshape(n, -1)
    buckets = max(1, max_points // (2 * v.shape[1]))
    size = -(-n // buckets)
    pad = buckets * size - n
    keep = [np.array([0, n - 1])]
    for k in range(v.shape[1]):
        col = np.concatenate([v[:, k], np.full(pad, np.nan)]).reshape(buckets, size)
        finite = ~np.all(np.isnan(col), axis=1)
        base = np.arange(buckets)[finite] * size
        keep.append(base + np.nanargmin(col[finite], axis=1))
        keep.append(base + np.nanargmax(col[finite], axis=1))
    return np.unique(np.concatenate(keep))


def decimation_mask(n: int, fraction: float, seed: int) -> np.ndarray:
    """Keep each of ``n`` instants with probability 1 - ``fraction`` (first and last always kept)."""
    if not 0.0 <= fraction < 1.0:
        raise UserError(f"--decimate {fraction}: must be in [0, 1) (the fraction of the data dropped)")
    keep = np.random.default_rng(seed).random(n) >= fraction
    if n:
        keep[0] = keep[-1] = True
    return keep


class _Data:
    """The recording's series, thinned to the kept instants."""

    def __init__(self, rec, kept_t: np.ndarray | None, root: str = "") -> None:
        self.rec = rec
        self.kept_t = kept_t  # the instants drawn (None: all)
        self.root = root  # a fleet vehicle's ("/vehicles/3"): the contract's variables are read below it
        self._cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def drawn(cls, rec, fraction: float, seed: int) -> "_Data":
        """The recording with ``fraction`` of its instants dropped (the same in every series: drawn
        on their union)."""
        paths = rec.scalar_paths()
        if fraction > 0 and paths:
            all_t = np.unique(np.concatenate([rec.scalars(p)[0] for p in paths]))
            return cls(rec, all_t[decimation_mask(len(all_t), fraction, seed)])
        decimation_mask(0, fraction, seed)  # checks the fraction
        return cls(rec, None)

    def below(self, root: str) -> "_Data":
        """The same recording and kept instants, its variables read below ``root`` (a fleet vehicle)."""
        return _Data(self.rec, self.kept_t, root)

    def get(self, path: str):
        """(t, values) of a Scalars entity at the kept instants, thinned for drawing; None if absent."""
        if path not in self._cache:
            if path not in self.rec.temporal or "Scalars:scalars" not in self.rec.temporal[path]:
                self._cache[path] = None
            else:
                self._cache[path] = self._thinned(*self.rec.scalars(path))
        return self._cache[path]

    def variable(self, name: str):
        """(t, values) of one of the contract's variables (``"x"``, ``"spc"``; either layout), as :meth:`get`."""
        key = f"variable {name}"
        if key not in self._cache:
            root = self.root
            self._cache[key] = (self._thinned(*self.rec.series(name, root)) if self.rec.has_series(name, root)
                                else None)
        return self._cache[key]

    def row(self, key: str):
        """A panel's data: the contract's variable ``key`` (:meth:`variable`), else the entity ``key`` (:meth:`get`)."""
        return self.variable(key) if key in L.SERIES else self.get(key)

    def _thinned(self, t: np.ndarray, v: np.ndarray):
        if self.kept_t is not None:
            m = np.isin(t, self.kept_t)
            t, v = t[m], v[m]
        idx = envelope(len(t), v)
        return t[idx], v[idx]


    def track(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(t, x, y) of the horizontal position, x and y thinned at the same instants (each thinned
        on its own would pair points of different times, and differ in length); None if absent."""
        if "track" not in self._cache:
            root = self.root
            if not (self.rec.has_series("x", root) and self.rec.has_series("y", root)):
                self._cache["track"] = None
            else:
                t, xs = self.rec.series("x", root)
                ys = np.interp(t, *self.rec.series("y", root))
                if self.kept_t is not None:
                    m = np.isin(t, self.kept_t)
                    t, xs, ys = t[m], xs[m], ys[m]
                idx = envelope(len(t), np.column_stack([xs, ys]))
                self._cache["track"] = (t[idx], xs[idx], ys[idx])
        return self._cache["track"]


def _save(fig, out: Path, name: str, written: list) -> None:
    path = out / f"{name}.png"
    fig.savefig(path, dpi=fig.dpi)
    import matplotlib.pyplot as plt

    plt.close(fig)
    written.append(path)


def _time_figure(data: _Data, title: str, rows: list, out: Path, name: str, written: list, dpi: int) -> None:
    import matplotlib.pyplot as plt

    present = [(key, label, unit) for key, label, unit in rows if data.row(key) is not None]
    if not present:
        return
    fig, axes = plt.subplots(len(present), 1, sharex=True, figsize=(10, 1.9 * len(present) + 1.0), dpi=dpi,
                             squeeze=False)
    for ax, (key, label, unit) in zip(axes[:, 0], present):
        t, v = data.row(key)
        if v.ndim == 1:
            ax.plot(t, v, lw=1.0, label=label)
        else:
            names = data.rec.series_names(key)
            for k in range(v.shape[1]):
                ax.plot(t, v[:, k], lw=1.0, label=names[k] if k < len(names) else f"{label}[{k}]")
        overlay = _REFERENCE_OVERLAY.get(key)
        if overlay is not None and data.get(overlay[0]) is None:
            overlay = None
        if overlay is not None:
            tr, vr = data.get(overlay[0])
            ax.plot(tr, vr if overlay[1] is None else vr[:, overlay[1]], lw=0.9, ls="--", color="0.4",
                    label=f"reference {overlay[2]}")
        ax.set_ylabel(f"{label}\n({unit})" if unit else label, fontsize=8)
        ax.grid(True, alpha=0.3)
        if v.ndim > 1 or overlay is not None:
            ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("simulated time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, out, name, written)


def _status_figure(data: _Data, out: Path, written: list, dpi: int) -> None:
    """Each status flag on its own row (0/1 steps), then the buffer's fill and capacity."""
    import matplotlib.pyplot as plt

    flags, buffer = data.get(L.STATUS_FLAGS), data.get(L.STATUS_BUFFER)
    if flags is None and buffer is None:
        return
    names = list(FLAG_NAMES) if flags is not None else []
    rows = len(names) + (buffer is not None)
    fig, axes = plt.subplots(rows, 1, sharex=True, figsize=(10, 0.9 * len(names) + 2.2 * (buffer is not None) + 1),
                             dpi=dpi, squeeze=False, gridspec_kw={"height_ratios": [1] * len(names)
                                                                  + ([2.5] if buffer is not None else [])})
    for k, name in enumerate(names):
        ax = axes[k, 0]
        t, v = flags
        ax.step(t, v[:, k], where="post", lw=1.0, color=f"C{k}")
        ax.fill_between(t, 0, v[:, k], step="post", alpha=0.25, color=f"C{k}")
        ax.set_ylim(-0.15, 1.15)
        ax.set_yticks([0, 1])
        ax.set_ylabel(name, rotation=0, ha="right", va="center", fontsize=8)
        ax.grid(True, alpha=0.3)
    if buffer is not None:
        ax = axes[-1, 0]
        t, v = buffer
        v = v.reshape(len(t), -1)
        labels = data.rec.series_names(L.STATUS_BUFFER)
        for k in range(v.shape[1]):
            ax.step(t, v[:, k], where="post", lw=1.0, ls="-" if k == 0 else "--",
                    label=labels[k] if k < len(labels) else f"buffer[{k}]")
        ax.set_ylabel("buffer\n(waypoints)", fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("simulated time (s)")
    fig.suptitle("Status")
    fig.tight_layout()
    _save(fig, out, "status", written)


def _ground_track(data: _Data, out: Path, written: list, dpi: int, name: str = "ground_track",
                  title: str = "") -> None:
    import matplotlib.pyplot as plt

    track, z = data.track(), data.variable("z")
    if track is None:
        return
    fig, (top, alt) = plt.subplots(1, 2, figsize=(13, 6), dpi=dpi, gridspec_kw={"width_ratios": [1, 1.2]})
    east, north = -track[2], track[1]
    top.plot(east, north, lw=1.2, label="track")
    top.plot(east[:1], north[:1], "go", label="start")
    top.plot(east[-1:], north[-1:], "rs", label="end")
    top.plot([0], [0], "k^", label="home")
    wps, labels = data.rec.waypoints()
    if len(wps):
        top.plot(-wps[:, 1], wps[:, 0], "x", color="tab:orange", ms=6 if len(wps) > 100 else 8,
                 label=f"waypoints ({len(wps)})")
        every = max(1, -(-len(wps) // MAX_WAYPOINT_LABELS))
        for i in sorted(set(range(0, len(wps), every)) | {len(wps) - 1}):
            (wx, wy, _), lab = wps[i], labels[i]
            top.annotate(lab, (-wy, wx), fontsize=7, xytext=(3, 3), textcoords="offset points")
    _map_axes(top, "East = -y (m)", "North = x (m)", "Ground track")
    if z is not None:
        alt.plot(z[0], z[1], lw=1.2, label="z")
        ref = data.get("/reference/position")
        if ref is not None:
            alt.plot(ref[0], ref[1][:, 2], "--", color="0.4", lw=0.9, label="z^h")
        alt.set_xlabel("simulated time (s)")
        alt.set_ylabel("altitude z (m)")
        alt.grid(True, alpha=0.3)
        alt.legend(fontsize=8)
        alt.set_title("Altitude")
    else:
        alt.set_visible(False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, out, name, written)


def _map_axes(ax, xlabel: str, ylabel: str, title: str) -> None:
    """A ground track's axes: East across, North up, one metre the same length on both, a legend."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)


def fleet_roots(rec) -> list[str]:
    """The fleet vehicles' roots (``/vehicles/<id>``, by id) whose positions the recording holds."""
    ids = {int(m.group(1)) for p in rec.scalar_paths() if (m := _VEHICLE_ROOT.match(p))}
    return [L.vehicle_root(i) for i in sorted(ids) if rec.has_series("x", L.vehicle_root(i))]


_VEHICLE_ROOT = re.compile(r"^/vehicles/(\d+)/")


def _fleet_track(data: _Data, roots: list[str], out: Path, written: list, dpi: int) -> None:
    """Every vehicle's ground track in the fleet's common frame (each home where its ``world`` is) and
    their heights, one colour per vehicle, as the fleet's 3D view draws them."""
    import matplotlib.pyplot as plt

    fig, (top, alt) = plt.subplots(1, 2, figsize=(13, 6), dpi=dpi, gridspec_kw={"width_ratios": [1, 1.2]})
    for k, root in enumerate(roots):
        view = data.below(root)
        track, z = view.track(), view.variable("z")
        home = data.rec.static.get(f"{root}/world", {}).get("Transform3D:translation")
        dx, dy = (np.asarray(home[0], dtype=np.float64).ravel()[:2] if home else (0.0, 0.0))
        colour = tuple(c / 255 for c in L.VEHICLE_COLORS[k % len(L.VEHICLE_COLORS)])
        label = f"robot {root.rsplit('/', 1)[-1]}"
        top.plot(-(track[2] + dy), track[1] + dx, lw=1.2, color=colour, label=label)
        top.plot([-dy], [dx], "^", color=colour)
        if z is not None:
            alt.plot(z[0], z[1], lw=1.2, color=colour, label=label)
    _map_axes(top, "East (m, from the first home)", "North (m)", "Ground tracks (homes: triangles)")
    alt.set_xlabel("simulated time (s)")
    alt.set_ylabel("altitude z (m)")
    alt.grid(True, alpha=0.3)
    alt.legend(fontsize=8)
    alt.set_title("Altitudes")
    fig.suptitle(f"Fleet of {len(roots)}")
    fig.tight_layout()
    _save(fig, out, "fleet", written)


def _animate(data: _Data, path: Path, frames: int, fps: int, dpi: int) -> int:
    import matplotlib.pyplot as plt

    track = data.track()
    if track is None:
        raise UserError(f"{data.rec.path}: no positions to animate (x and y of /outputs/position)")
    t, east, north = track[0], -track[2], track[1]
    zt = data.variable("z")
    z = np.interp(t, zt[0], zt[1]) if zt is not None else np.zeros_like(t)
    yaw_s = data.variable("Bz")
    yaw = np.interp(t, yaw_s[0], np.unwrap(yaw_s[1])) if yaw_s is not None else np.zeros_like(t)
    n = len(t)
    idx = np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int))
    fig, (top, alt) = plt.subplots(1, 2, figsize=(10, 5), dpi=dpi, gridspec_kw={"width_ratios": [1, 1]})
    span = max(np.ptp(east), np.ptp(north), 2.0)
    cx, cy = (east.max() + east.min()) / 2, (north.max() + north.min()) / 2
    top.set_xlim(cx - 0.6 * span, cx + 0.6 * span)
    top.set_ylim(cy - 0.6 * span, cy + 0.6 * span)
    top.set_aspect("equal")
    top.set_xlabel("East = -y (m)")
    top.set_ylabel("North = x (m)")
    top.grid(True, alpha=0.3)
    top.plot([0], [0], "k^")
    wps, _ = data.rec.waypoints()
    if len(wps):
        top.plot(-wps[:, 1], wps[:, 0], "x", color="tab:orange", ms=7)
    trail, = top.plot([], [], lw=1.2, color="tab:blue")
    body, = top.plot([], [], "o", color="goldenrod", ms=9)
    nose, = top.plot([], [], lw=2.5, color="tab:red")
    alt.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
    alt.set_ylim(min(0.0, z.min()) - 0.5, z.max() + 0.5)
    alt.set_xlabel("simulated time (s)")
    alt.set_ylabel("altitude z (m)")
    alt.grid(True, alpha=0.3)
    alt_line, = alt.plot([], [], lw=1.2)
    title = fig.suptitle("")
    arrow = 0.08 * span

    def draw(k):
        i = idx[k]
        trail.set_data(east[:i + 1], north[:i + 1])
        body.set_data([east[i]], [north[i]])
        # heading: yaw from North counter-clockwise; East = -y, so the nose points (-sin, cos)
        nose.set_data([east[i], east[i] - arrow * math.sin(yaw[i])], [north[i], north[i] + arrow * math.cos(yaw[i])])
        alt_line.set_data(t[:i + 1], z[:i + 1])
        title.set_text(f"t = {t[i]:.1f} s")
        return trail, body, nose, alt_line, title

    # Blit by hand: the axes, grid and labels are drawn once; each frame only redraws the
    # moving artists onto a copy of that background (FuncAnimation redraws everything twice).
    from PIL import Image

    artists = (trail, body, nose, alt_line, title)
    for a in artists:
        a.set_animated(True)
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    def frame(k):
        canvas.restore_region(background)
        for a in draw(k):
            fig.draw_artist(a)
        return Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy())

    # one palette for every frame, from the last one (it shows every colour: the whole trail)
    palette = frame(len(idx) - 1).quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    images = [frame(k).quantize(palette=palette, dither=Image.Dither.NONE) for k in range(len(idx))]
    plt.close(fig)
    try:
        images[0].save(str(path), save_all=True, append_images=images[1:], duration=max(1, round(1000 / fps)),
                       loop=0, optimize=False)
    except OSError as exc:
        raise UserError(f"--animate {path}: cannot write ({exc.strerror or exc})") from None
    return len(idx)


def plot_recording(path, out_dir=None, *, decimate: float = 0.0, seed: int = 0, animate=None,
                   frames: int = 150, fps: int = 10, dpi: int = 100, notes=None) -> list[Path]:
    """Write the figures (and the animation) of the recording at ``path``; returns the files.

    ``notes(text)`` hears what a reader should know about the plots (a truncated file, a
    figure left out for want of its data); default: nothing is said.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    from sitl.runtime.recording.reader import read_recording

    rec = read_recording(path, select=lambda entity, component: component == "Scalars:scalars"
                         or entity == L.WAYPOINTS or (entity.endswith("/world") and "translation" in component))
    out = Path(out_dir) if out_dir is not None else Path(path).parent / f"{Path(path).stem}_plots"
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a directory")
    if not out.parent.exists():
        raise UserError(f"--out {out}: directory {out.parent} does not exist")
    if animate is not None:
        anim = Path(animate)
        if not anim.parent.exists():
            raise UserError(f"--animate {anim}: directory {anim.parent} does not exist")
        if anim.suffix.lower() != ".gif":
            raise UserError(f"--animate {anim}: the animation is a GIF (give a .gif path)")
    if frames < 2:
        raise UserError(f"--frames {frames}: at least 2")
    data = _Data.drawn(rec, decimate, seed)
    if not rec.scalar_paths():
        raise UserError(f"{path}: holds no time series to plot")
    out.mkdir(exist_ok=True)
    written: list[Path] = []
    shown = set()
    roots = fleet_roots(rec)
    for root in roots:  # a fleet: each vehicle's figures, its id in their names and titles
        view, rid = data.below(root), root.rsplit("/", 1)[-1]
        for name, (title, rows, unit) in FIGURES.items():
            _time_figure(view, f"{title}, robot {rid}", [(p, lab, unit) for p, lab in rows], out,
                         f"vehicle_{rid}_{name}", written, dpi)
        _ground_track(view, out, written, dpi, f"vehicle_{rid}_ground_track", f"Robot {rid}")
        shown.update(root + p for p in (*L.SERIES_GROUPS, *L.LEGACY_SERIES_PATHS.values()))
    if len(roots) > 1:
        _fleet_track(data, roots, out, written, dpi)
    for name, (title, rows, unit) in FIGURES.items():
        _time_figure(data, title, [(p, lab, unit) for p, lab in rows], out, name, written, dpi)
    shown.update(L.SERIES_GROUPS, L.LEGACY_SERIES_PATHS.values())
    _time_figure(data, "Reference and tracking",
                 [(L.TRACKING_ERROR, "tracking error", "m"), (L.REFERENCE_POSITION, "x^h", "m"),
                  (L.REFERENCE_VELOCITY, "v^h", "m/s"), (L.REFERENCE_YAW, "Bz^h", "rad")],
                 out, "tracking", written, dpi)
    _status_figure(data, out, written, dpi)
    shown.update((L.TRACKING_ERROR, L.REFERENCE_POSITION, L.REFERENCE_VELOCITY, L.REFERENCE_YAW,
                  L.STATUS_FLAGS, L.STATUS_BUFFER))
    others = [p for p in rec.scalar_paths() if p not in shown]
    for k in range(0, len(others), 6):
        _time_figure(data, "Other recorded variables", [(p, p.rsplit("/", 1)[-1], "") for p in others[k:k + 6]],
                     out, f"other_{k // 6 + 1}", written, dpi)
    _ground_track(data, out, written, dpi)
    if notes is not None:
        if rec.truncated:
            end = max((rec.scalars(p)[0][-1] for p in rec.scalar_paths() if len(rec.scalars(p)[0])), default=0.0)
            notes(f"{path} ends abruptly (the simulator stopped without finishing it): plotted up to "
                  f"t = {end:.1f} s, the last data flushed")
        expected = [f"vehicle_{root.rsplit('/', 1)[-1]}_{name}" for root in roots for name in (*FIGURES, "ground_track")]
        if not roots:  # the single vehicle's (a fleet records no reference, tracking or status per vehicle yet)
            expected = [*FIGURES, "tracking", "status", "ground_track"]
        missing = [name for name in expected if not any(w.stem == name for w in written)]
        if missing:
            notes(f"no figure for {', '.join(missing)}: the recording holds no data for "
                  f"{'them' if len(missing) > 1 else 'it'}")
    if animate is not None:
        _animate(data, Path(animate), frames, fps, dpi)
        written.append(Path(animate))
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.rrd", help="a recording (sitl --record, sitl-tools import-log)")
    parser.add_argument("--out", metavar="DIR", help="folder for the PNG figures (default: FILE_plots next to the file)")
    parser.add_argument("--animate", metavar="OUT.gif", help="also write an animation of the flight")
    parser.add_argument("--decimate", type=float, default=0.0, metavar="P",
                        help="drop each instant with probability P, 0..1 (the source's sesgo; default 0)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="seed of --decimate's draw (default 0)")
    parser.add_argument("--frames", type=int, default=150, metavar="N", help="animation frames (default 150)")
    parser.add_argument("--fps", type=int, default=10, metavar="N", help="animation frames per second (default 10)")
    parser.add_argument("--dpi", type=int, default=100, metavar="N",
                        help=f"figure resolution, {DPI_RANGE[0]}..{DPI_RANGE[1]} (default 100)")


def run(args: argparse.Namespace) -> int:
    if not math.isfinite(args.decimate):
        raise UserError(f"--decimate {args.decimate}: must be in [0, 1)")
    if args.fps < 1:
        raise UserError(f"--fps {args.fps}: must be >= 1")
    if not DPI_RANGE[0] <= args.dpi <= DPI_RANGE[1]:
        raise UserError(f"--dpi {args.dpi}: must be in {DPI_RANGE[0]}..{DPI_RANGE[1]} (a figure's pixels grow "
                        "with its square)")
    import sys

    written = plot_recording(args.file, args.out, decimate=args.decimate, seed=args.seed, animate=args.animate,
                             frames=args.frames, fps=args.fps, dpi=args.dpi,
                             notes=lambda text: print(f"sitl-tools plot: {text}", file=sys.stderr))
    for path in written:
        print(path)
    return 0
