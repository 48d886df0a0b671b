"""Reading a recording back: an .rrd file into numpy arrays per entity.

    rec = read_recording("flight.rrd")
    t, x = rec.series("x")                      # the contract's variables by name (/outputs/position's x)
    t, err = rec.scalars("/tracking/error")     # any Scalars entity; (N,) or (N, k)
    t, pos, quat = rec.poses()                  # the helicopter's Transform3D rows
    for t, source, level, text in rec.events(): ...

Built on ``rerun.chunk.RrdReader``. Times are simulated seconds (the
``sim_time`` timeline); rows are sorted by time. A file that ends abruptly
(the simulator was killed before it could finish it) is read up to its last
complete message, with a warning. Anything that is not a readable recording
raises :class:`RecordingError`, a :class:`~sitl.runtime.participant.UserError` (exit 2 in
the command-line tools).
"""

from __future__ import annotations

import logging
import os
import re
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitl.runtime.participant import UserError
from sitl.runtime.recording import layout as L

__all__ = ["read_recording", "Recording", "RecordingError", "Column"]

log = logging.getLogger("sitl.runtime.recording")

_TRUNCATED = re.compile(r"Message payload \(start (\d+), length \d+\) exceeds file size")
_HEADER_BYTES = 16


class RecordingError(UserError):
    """The file is missing or is not a readable Rerun recording."""


class Column:
    """One component of one entity over time: ``values[i]`` is the component batch of row ``i``.

    Time series of fixed width (every ``Scalars`` entity the layout writes) are held as one
    (N, k) array, ``block``, not as N small arrays: an 8-hour recording stays a few hundred MB.
    """

    __slots__ = ("time_ns", "period_ns", "block", "_values")

    def __init__(self, time_ns: np.ndarray, values: list | None = None, block: np.ndarray | None = None) -> None:
        self.time_ns, self.block, self._values = time_ns, block, values
        self.period_ns = 0  # the recording's control period (set by read_recording; 0: unknown)

    @property
    def step(self) -> np.ndarray | None:
        """The control step of each row (its time over the recording's period); None if unknown."""
        if not self.period_ns:
            return None
        return (self.time_ns + self.period_ns // 2) // self.period_ns

    @property
    def values(self) -> list:
        """Per row: a numpy array (numbers) or a list (strings)."""
        if self._values is None:
            self._values = list(self.block)
        return self._values

    @property
    def t(self) -> np.ndarray:
        return self.time_ns / 1e9


@dataclass
class Recording:
    """What an .rrd file holds, per entity path and component (``"Scalars:scalars"``, ...)."""

    path: Path
    application_id: str
    recording_id: str
    temporal: dict[str, dict[str, Column]] = field(default_factory=dict)
    static: dict[str, dict[str, list]] = field(default_factory=dict)
    truncated: bool = False
    period_ns: int = 0
    """The control period: the median time between the rows of the longest time series (0: none)."""

    # -- discovery ------------------------------------------------------------
    def entities(self) -> list[str]:
        return sorted(set(self.temporal) | set(self.static))

    def scalar_paths(self) -> list[str]:
        """Every entity holding time series (``Scalars``), in path order."""
        return sorted(p for p, comps in self.temporal.items() if "Scalars:scalars" in comps)

    def has(self, path: str, component: str | None = None) -> bool:
        comps = self.temporal.get(path, {})
        return bool(comps) if component is None else component in comps

    # -- time series -----------------------------------------------------------
    def scalars(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        """(t in s, values) of a Scalars entity: values (N,) for one series, (N, k) for k."""
        col = self.temporal.get(path, {}).get("Scalars:scalars")
        if col is None:
            raise KeyError(f"{self.path}: no time series at {path}")
        if col.block is not None:
            values = col.block.astype(np.float64, copy=False)
            return col.t, (values[:, 0] if values.shape[1] == 1 else values)
        lengths = {len(v) for v in col.values}
        if lengths == {1}:
            values = np.fromiter((v[0] for v in col.values), dtype=np.float64, count=len(col.values))
        elif len(lengths) == 1:
            values = np.vstack(col.values).astype(np.float64)
        else:
            k = max(lengths)
            values = np.full((len(col.values), k), np.nan)
            for i, v in enumerate(col.values):
                values[i, :len(v)] = v
        return col.t, values

    def held(self, path: str, t: np.ndarray) -> np.ndarray:
        """The values of a Scalars entity at the times ``t`` (s): each the last row's at or before it.

        The slow series (:data:`sitl.runtime.recording.layout.HELD_PATHS`: reference, status,
        true wind) are recorded on change only, so this is their value at every control
        period when ``t`` is the time of an every-period series (``rec.series("x")[0]``).
        NaN before the first row.
        """
        times, values = self.scalars(path)
        k = np.searchsorted(np.round(times * 1e9), np.round(np.asarray(t, dtype=np.float64) * 1e9), side="right") - 1
        out = values[np.maximum(k, 0)].astype(np.float64, copy=True)
        out[k < 0] = np.nan
        return out

    def steps(self, path: str) -> np.ndarray | None:
        col = self.temporal.get(path, {}).get("Scalars:scalars")
        return None if col is None else col.step

    def series(self, name: str, root: str = "") -> tuple[np.ndarray, np.ndarray]:
        """One of the contract's 18 variables by name (``"spc"``, ``"x"``, ``"Wr"``, ...): (t in s, (N,)
        values), from its quantity's entity (:data:`~sitl.runtime.recording.layout.SERIES`) or, in a
        file of the layout before it, from the variable's own entity; ``root``: a fleet vehicle's
        (``"/vehicles/3"``). KeyError when the name is not one of them or the file lacks it."""
        place = self._place(name, root)
        if place is None:
            raise KeyError(f"{self.path}: no time series of {name!r} below {root or '/'}")
        path, k = place
        t, values = self.scalars(path)
        return t, (values if values.ndim == 1 else values[:, k])

    def has_series(self, name: str, root: str = "") -> bool:
        """Whether the file holds the contract's variable ``name`` (either layout; see :meth:`series`)."""
        return self._place(name, root) is not None

    def _place(self, name: str, root: str) -> tuple[str, int] | None:
        """(entity, series index) of the variable ``name`` below ``root`` in this file's layout; None: absent."""
        try:
            path, k = L.SERIES[name]
        except KeyError:
            raise KeyError(f"{name!r} is not one of {sorted(L.SERIES)}") from None
        col = self.temporal.get(root + path, {}).get("Scalars:scalars")
        if col is not None:
            return (root + path, k) if col.block is None or col.block.shape[1] > k else None
        legacy = root + L.LEGACY_SERIES_PATHS[name]
        return (legacy, 0) if self.has(legacy, "Scalars:scalars") else None

    def series_names(self, path: str) -> list[str]:
        """The names the layout gave the series of an entity (SeriesLines), or the path's leaf."""
        names = self.static.get(path, {}).get("SeriesLines:names")
        if names:
            return list(names)
        return [path.rsplit("/", 1)[-1]]

    # -- 3D scene and events ------------------------------------------------------
    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, translation (N, 3) m, quaternion (N, 4) xyzw) of the helicopter."""
        comps = self.temporal.get(L.HELICOPTER, {})
        tr, q = comps.get("Transform3D:translation"), comps.get("Transform3D:quaternion")
        if tr is None:
            return np.empty(0), np.empty((0, 3)), np.empty((0, 4))
        pos = np.vstack([np.asarray(v, dtype=np.float64).reshape(-1, 3)[:1] for v in tr.values])
        quat = (np.vstack([np.asarray(v, dtype=np.float64).reshape(-1, 4)[:1] for v in q.values])
                if q is not None else np.tile([0.0, 0.0, 0.0, 1.0], (len(pos), 1)))
        return tr.t, pos, quat

    def waypoints(self) -> tuple[np.ndarray, list[str]]:
        """Every waypoint received, in order (one row of ``/world/waypoints`` each): positions (N, 3) m, labels."""
        comps = self.temporal.get(L.WAYPOINTS, {})
        pos, labels = comps.get("Points3D:positions"), comps.get("Points3D:labels")
        if pos is None or not pos.values:
            return np.empty((0, 3)), []
        points = np.vstack([np.asarray(v, dtype=np.float64).reshape(-1, 3) for v in pos.values])
        names = ([name for row in labels.values for name in row] if labels is not None and labels.values
                 else [""] * len(points))
        return points, names

    def trail(self) -> np.ndarray:
        """The trail's points in order (M, 3) m, strips joined (the shared joints once)."""
        col = self.temporal.get(L.TRAIL, {}).get("LineStrips3D:strips")
        if col is None:
            return np.empty((0, 3))
        parts = []
        for i, strips in enumerate(col.values):
            for strip in strips:
                pts = np.asarray(strip, dtype=np.float64).reshape(-1, 3)
                parts.append(pts if not parts else pts[1:])
        return np.vstack(parts) if parts else np.empty((0, 3))

    def events(self, source: str | None = None, root: str = "") -> list[tuple[float, str, str, str]]:
        """(t, source, level, text) of every text event below ``root + /events/``, by time (``source``:
        only that one; ``root``: a fleet vehicle's, ``"/vehicles/3"``)."""
        out = []
        prefix = root + L.EVENTS + "/"
        for path, comps in self.temporal.items():
            if not path.startswith(prefix) or "TextLog:text" not in comps:
                continue
            src = path[len(prefix):]
            if source is not None and src != source:
                continue
            text, level = comps["TextLog:text"], comps.get("TextLog:level")
            for i, t in enumerate(text.t):
                for j, line in enumerate(text.values[i]):
                    lv = level.values[i][j] if level is not None and len(level.values[i]) > j else "INFO"
                    out.append((float(t), src, lv, line))
        out.sort(key=lambda e: e[0])
        return out


def read_recording(path: str | os.PathLike, select=None) -> Recording:
    """Read an .rrd file (the first recording in it) into a :class:`Recording`.

    ``select(entity, component) -> bool`` reads only the columns it accepts (e.g. only the
    time series, for plots of long recordings); None reads everything.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file")
    if p.is_dir():
        raise RecordingError(f"{p}: is a directory, not an .rrd file")
    tmp = None
    try:
        try:
            rec, parts = _read_chunks(p, p, select)
        except Exception as exc:
            m = _TRUNCATED.search(str(exc))
            if not m:
                raise
            # Killed while writing: keep every complete message before the torn one.
            cut = max(0, int(m.group(1)) - _HEADER_BYTES)
            fd, tmp = tempfile.mkstemp(suffix=".rrd")
            with os.fdopen(fd, "wb") as out, open(p, "rb") as src:
                out.write(src.read(cut))
            rec, parts = _read_chunks(Path(tmp), p, select)
            rec.truncated = True
            log.warning("%s ends abruptly (the recorder did not finish it); read up to byte %d", p, cut)
    except RecordingError:
        raise
    except Exception as exc:
        raise RecordingError(f"{p}: not a readable Rerun recording ({_first_line(exc)})") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
    joined: dict = {}
    for entity in list(parts):
        comps = parts.pop(entity)  # each part freed once joined: the peak is the result plus one entity
        for name in list(comps):
            pieces = comps.pop(name)
            time_ns = _shared(joined, np.concatenate([pc[0] for pc in pieces]))
            blocks = [pc[1] for pc in pieces]
            widths = {b.shape[1] for b in blocks if isinstance(b, np.ndarray)}
            if len(widths) == 1 and all(isinstance(b, np.ndarray) for b in blocks):
                block, values = np.concatenate(blocks), None
            else:
                block, values = None, [v for b in blocks for v in (list(b) if isinstance(b, np.ndarray) else b)]
            order = np.argsort(time_ns, kind="stable")
            if not np.all(order[:-1] < order[1:]):
                time_ns = time_ns[order]
                if block is not None:
                    block = block[order]
                else:
                    values = [values[i] for i in order]
            rec.temporal.setdefault(entity, {})[name] = Column(time_ns, values, block)
    rec.period_ns = _period_ns(rec)
    for comps in rec.temporal.values():
        for col in comps.values():
            col.period_ns = rec.period_ns
    return rec


def _period_ns(rec: Recording) -> int:
    """The median spacing of the longest Scalars column (a recorder's every-period series: exact)."""
    cols = [c["Scalars:scalars"].time_ns for c in rec.temporal.values() if "Scalars:scalars" in c]
    longest = max(cols, key=len, default=np.empty(0, dtype=np.int64))
    if len(longest) < 2:
        return 0
    return max(0, int(np.median(np.diff(longest))))


def _read_chunks(source: Path, name: Path, select=None) -> tuple[Recording, dict]:
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a footer-less file is fine: we stream it
        reader = RrdReader(source)
        recordings = reader.recordings()
        if not recordings:
            raise RecordingError(f"{name}: holds no recording")
        entry = recordings[0]
        rec = Recording(name, entry.application_id, entry.recording_id)
        parts: dict[str, dict[str, list]] = {}
        shared: dict = {}
        for chunk in reader.stream(store=entry):
            _take_chunk(chunk, rec, parts, select, shared)
    return rec, parts


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _to_python(array) -> list:
    """A list<...> arrow column as one numpy array (numbers) or list (strings) per row."""
    import pyarrow as pa

    out = []
    for i in range(len(array)):
        item = array[i]
        if not item.is_valid:
            out.append(np.empty(0))
            continue
        values = item.values
        t = values.type
        if pa.types.is_string(t) or pa.types.is_large_string(t):
            out.append(values.to_pylist())
        elif pa.types.is_fixed_size_list(t):
            out.append(_fixed(values))
        elif pa.types.is_list(t) or pa.types.is_large_list(t):
            out.append([_fixed(v.values) if pa.types.is_fixed_size_list(v.values.type)
                        else v.values.to_numpy(zero_copy_only=False) for v in values])
        else:
            out.append(np.array(values.to_numpy(zero_copy_only=False)))
    return out


def _fixed(values) -> np.ndarray:
    """A fixed_size_list<number>[k] arrow array as an (N, k) numpy array."""
    k = values.type.list_size
    return np.array(values.flatten().to_numpy(zero_copy_only=False)).reshape(len(values), k)


def _scalars_fast(array) -> np.ndarray | list | None:
    """list<double> rows without a per-row Python loop: an (N, k) array when every row has k
    values (the layout's time series), a list of arrays when they differ, None if not numbers."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if not (pa.types.is_list(array.type) and pa.types.is_floating(array.type.value_type)):
        return None
    if array.null_count:
        return None
    lengths = pc.list_value_length(array).to_numpy(zero_copy_only=False)
    flat = array.flatten().to_numpy(zero_copy_only=False).astype(np.float64)
    if len(lengths) and np.all(lengths == lengths[0]) and lengths[0] > 0:
        return flat.reshape(len(lengths), int(lengths[0]))
    return list(np.split(flat, np.cumsum(lengths)[:-1]))


def _shared(cache: dict, a: np.ndarray) -> np.ndarray:
    """``a``, or an equal array seen before (kept once; read-only, since it is shared)."""
    a.flags.writeable = False
    key = (a.dtype.str, len(a), int(a[0]) if len(a) else 0, int(a[-1]) if len(a) else 0)
    for seen in cache.get(key, ()):
        if np.array_equal(seen, a):
            return seen
    cache.setdefault(key, []).append(a)
    return a


def _take_chunk(chunk, rec: Recording, parts: dict, select=None, shared: dict | None = None) -> None:
    import pyarrow as pa

    batch = chunk.to_record_batch()
    names = batch.schema.names
    entity = chunk.entity_path
    if chunk.is_static or L.TIMELINE not in names:
        if chunk.is_static:
            comps = rec.static.setdefault(entity, {})
            for i, f in enumerate(batch.schema):
                if f.metadata and f.metadata.get(b"rerun:kind") == b"data":
                    col = batch.column(i)
                    row = col[len(col) - 1]
                    comps[f.name] = row.values.to_pylist() if row.is_valid else []
        return
    # copies, not views (a view would keep the chunk's whole decoded message alive), shared
    # between the entities logged with the same indexes (every time series of one batch)
    time_ns = _shared(shared, np.array(batch.column(names.index(L.TIMELINE)).cast(pa.int64())
                                       .to_numpy(zero_copy_only=False)))
    for i, f in enumerate(batch.schema):
        if not (f.metadata and f.metadata.get(b"rerun:kind") == b"data"):
            continue
        if select is not None and not select(entity, f.name):
            continue
        col = batch.column(i)
        values = _scalars_fast(col)
        if values is None:
            values = _to_python(col)
        parts.setdefault(entity, {}).setdefault(f.name, []).append((time_ns, values))
