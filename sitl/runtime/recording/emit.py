"""Columnar writers for the layout: numpy arrays in, ``send_columns`` calls out.

Shared by the recorder's writer thread and ``sitl-tools import-log`` so a
simulated flight and an imported real one have the same layout. Every
function takes the recording stream explicitly (never the global one).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sitl.runtime.recording import layout as L

__all__ = ["time_indexes", "send_scalars", "send_poses", "send_trail", "send_text", "send_waypoints",
           "send_targets", "send_helicopter_scale", "send_points", "send_arrows", "TRAIL_STEPS", "OnChange"]

TRAIL_STEPS = 10
"""Rows per trail strip: the trail grows in strips of this many control periods (0.5 s at 50 ms)."""


class OnChange:
    """Which rows of a slowly changing series to send, batch after batch: the first row, each row
    whose value differs from the row before it, the row before each such change (so a plot draws
    a step, not a ramp), and a batch's last row when nothing was sent for ``refresh_steps`` rows
    or the batch is the last (so a live plot reaches the present, and a file its end).

    Lossless: the series' value at any row is the value of the last row sent at or before it
    (:meth:`sitl.runtime.recording.reader.Recording.held` reads it back so). NaN equals NaN here.
    """

    __slots__ = ("last", "refresh_steps", "_since")

    def __init__(self, refresh_steps: int) -> None:
        self.last: np.ndarray | None = None  # the previous batch's last row
        self.refresh_steps = refresh_steps
        self._since = 0                      # rows since the last one sent

    def keep(self, values: np.ndarray, final: bool = False) -> np.ndarray:
        """A boolean mask over the rows of ``values`` ((N,) or (N, k)), N > 0; ``final``: the last batch."""
        v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
        before = np.empty_like(v)
        before[1:] = v[:-1]
        before[0] = v[0] if self.last is None else self.last
        changed = ~((v == before) | (np.isnan(v) & np.isnan(before))).all(axis=1)
        if self.last is None:
            changed[0] = True
        keep = changed.copy()
        keep[:-1] |= changed[1:]
        sent = np.flatnonzero(keep)
        unsent = len(v) - 1 - sent[-1] if len(sent) else self._since + len(v)  # rows since the last sent
        if final or unsent >= self.refresh_steps:
            keep[-1] = True
            unsent = 0
        self._since = unsent
        self.last = v[-1].copy()
        return keep


def time_indexes(time_ns: np.ndarray) -> list:
    """The timeline for rows at ``time_ns`` (int64 ns of simulated time)."""
    import rerun as rr

    return [rr.TimeColumn(L.TIMELINE, duration=np.asarray(time_ns, dtype=np.int64).astype("timedelta64[ns]"))]


def send_scalars(rec, path: str, indexes: list, values: np.ndarray) -> None:
    """One Scalars row per index value: ``values`` is (N,) or (N, k) for k series on one entity.

    The column is built straight from the values with the SDK's own arrow type (a list of float64
    per row, as ``rr.Scalars.columns`` partitions it), without the SDK's per-call conversions."""
    import pyarrow as pa
    import rerun as rr

    v = np.asarray(values, dtype=np.float64)
    k = 1 if v.ndim == 1 else v.shape[1]
    flat = np.ascontiguousarray(v).reshape(-1)
    batch = rr.components.ScalarBatch(pa.array(flat), strict=True)
    offsets = np.arange(0, len(flat) + 1, k, dtype=np.int32)
    rec.send_columns(path, indexes=indexes, columns=[rr.ComponentColumn(rr.Scalars.descriptor_scalars(), batch,
                                                                              offsets=offsets)])


def send_outputs(rec, indexes: list, outputs: np.ndarray, root: str = "") -> None:
    """The 13 outputs, (13, N) in OUTPUT_NAMES order and physical units, as the layout's
    quantities (``/outputs/position`` ..., each entity its variables' series), below ``root``."""
    k = 0
    for path, names in L.OUTPUT_GROUPS.items():
        send_scalars(rec, root + path, indexes, outputs[k:k + len(names)].T)
        k += len(names)


def send_poses(rec, indexes: list, position_m: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
               yaw: np.ndarray) -> None:
    """The helicopter's Transform3D per row (translation m; Rz(yaw) Ry(pitch) Rx(roll))."""
    import rerun as rr

    rec.send_columns(L.HELICOPTER, indexes=indexes, columns=rr.Transform3D.columns(
        translation=np.asarray(position_m, dtype=np.float32),
        quaternion=L.quaternions(roll, pitch, yaw).astype(np.float32)))


def send_trail(rec, time_ns: np.ndarray, position_m: np.ndarray,
               previous: np.ndarray | None, strip_steps: int = TRAIL_STEPS, path: str = L.TRAIL) -> np.ndarray | None:
    """Append the trail: the new points in strips of ``strip_steps`` rows, each logged at the
    time of its last point and starting from the point before it (so the trail is continuous).
    ``path``: the trail's entity (a fleet's vehicle has its own under its root).

    Returns the last point, to pass as ``previous`` next time. Nothing already sent is re-sent.
    """
    import pyarrow as pa
    import rerun as rr

    n = len(position_m)
    if n == 0:
        return previous
    pts = np.asarray(position_m, dtype=np.float32).reshape(n, 3)
    ends = np.arange(strip_steps - 1, n, strip_steps)
    if not len(ends) or ends[-1] != n - 1:
        ends = np.append(ends, n - 1)
    starts = np.concatenate([[0], ends[:-1] + 1])
    # each strip: the previous strip's last point (if any), then its own points
    joint = np.concatenate([[previous is not None], np.ones(len(ends) - 1, dtype=bool)])
    lengths = (ends - starts + 1) + joint
    first = starts - joint                               # the index each strip's points start from
    take = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths - first, lengths)
    flat = pts[np.maximum(take, 0)]
    if previous is not None:
        flat[0] = previous
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    # built in one go with the SDK's own arrow type for the component (nullability included: the
    # viewer ignores a column whose physical type is not exactly the SDK's)
    strip_type = rr.components.LineStrip3DBatch._ARROW_DATATYPE
    strips = pa.ListArray.from_arrays(
        pa.array(offsets), pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel()), type=strip_type.value_type),
        type=strip_type)
    column = rr.ComponentColumn(rr.LineStrips3D.descriptor_strips(), rr.components.LineStrip3DBatch(strips, strict=True))
    rec.send_columns(path, indexes=time_indexes(time_ns[ends]), columns=[column])
    return pts[-1].copy()


def send_points(rec, path: str, indexes: list, positions_m: np.ndarray) -> None:
    """One point per row (m); colour and size are the entity's static style."""
    import rerun as rr

    pts = np.asarray(positions_m, dtype=np.float32).reshape(-1, 3)
    rec.send_columns(path, indexes=indexes,
                     columns=rr.Points3D.columns(positions=pts).partition(np.ones(len(pts), dtype=np.int64)))


def send_arrows(rec, path: str, indexes: list, origins_m: np.ndarray, vectors_m: np.ndarray) -> None:
    """One arrow per row from ``origins_m`` along ``vectors_m`` (m); a row whose vector is not finite
    is empty (no arrow). Colour and size are the entity's static style."""
    import rerun as rr

    origins = np.asarray(origins_m, dtype=np.float32).reshape(-1, 3)
    vectors = np.asarray(vectors_m, dtype=np.float32).reshape(-1, 3)
    drawn = np.isfinite(vectors).all(axis=1)
    cols = rr.Arrows3D.columns(vectors=vectors[drawn], origins=origins[drawn]).partition(drawn.astype(np.int64))
    rec.send_columns(path, indexes=indexes, columns=cols)


def send_text(rec, path: str, time_ns: Sequence[int], texts: Sequence[str], levels: Sequence[str]) -> None:
    """TextLog rows (levels: TRACE DEBUG INFO WARN ERROR CRITICAL)."""
    import rerun as rr

    if not texts:
        return
    rec.send_columns(path, indexes=time_indexes(np.asarray(time_ns)),
                     columns=rr.TextLog.columns(text=list(texts), level=list(levels)))


def send_waypoints(rec, time_ns: Sequence[int], positions_m: np.ndarray, labels: Sequence[str]) -> None:
    """One row per waypoint received, at the time it was received (only the new ones: the
    blueprint shows the entity's whole history, so every waypoint so far stays in view)."""
    import rerun as rr

    pts = np.asarray(positions_m, dtype=np.float32).reshape(-1, 3)
    # colour, size and label visibility are the entity's static style (layout.log_static)
    cols = rr.Points3D.columns(positions=pts, labels=list(labels)).partition(np.ones(len(pts), dtype=np.int64))
    rec.send_columns(L.WAYPOINTS, indexes=time_indexes(np.asarray(time_ns)), columns=cols)


def send_targets(rec, time_ns: Sequence[int], boxes: Sequence[tuple | None]) -> None:
    """The active target's tolerance box per change: ``(cx, cy, cz, hx, hy, hz, label)`` in m,
    or None when there is no active target (an empty row hides the box)."""
    import rerun as rr

    if not boxes:
        return
    centers, halves, labels, lengths = [], [], [], []
    for box in boxes:
        if box is None:
            lengths.append(0)
            continue
        cx, cy, cz, hx, hy, hz, label = box
        centers.append((cx, cy, cz))
        halves.append((hx, hy, hz))
        labels.append(label)
        lengths.append(1)
    cols = rr.Boxes3D.columns(  # colour and line width: the entity's static style
        centers=np.asarray(centers, dtype=np.float32).reshape(-1, 3),
        half_sizes=np.asarray(halves, dtype=np.float32).reshape(-1, 3),
        labels=labels,
    ).partition(lengths)
    rec.send_columns(L.TARGET, indexes=time_indexes(np.asarray(time_ns)), columns=cols)


def send_helicopter_scale(rec, time_ns: int, scale: float) -> None:
    """The helicopter's drawing scale from this time on.

    Logged on each part of the drawing (their own transforms, in the body frame), not on
    ``/world/helicopter``: a Transform3D row there without a translation would put the
    helicopter back at the origin (the viewer resolves a transform row as a whole).
    """
    import rerun as rr

    idx = time_indexes(np.array([time_ns]))
    for part in L.HELICOPTER_PARTS:
        rec.send_columns(f"{L.HELICOPTER}/{part}", indexes=idx,
                         columns=rr.Transform3D.columns(scale=np.full((1, 3), scale, dtype=np.float32)))
