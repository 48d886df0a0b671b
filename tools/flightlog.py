"""Flight logs as the identification reads and writes them: the recording contract's 18 variables.

A :class:`FlightLog` is a time column ``t`` (s) plus any of ``spc spx spy sph
sth`` (servo units, the *commanded* inputs), ``x y z`` (m), ``vx vy vz``
(m/s), ``Bx By Bz`` (rad), ``Wx Wy Wz`` (rad/s), ``Wr`` (rpm) -- the units of
the recording layout (``sitl.runtime.recording.layout``) and of the Status Module CSV
that ``sitl-tools import-log`` reads. Row ``k`` holds the state at the end of
control step ``k`` and the inputs commanded during it; row 0 is the state
before the first step.

CSV: a header row of names, then one row per sample, commas, full precision;
trailing ``# key: value`` comment lines carry metadata (readers that skip
``#`` lines, like import-log's, ignore them). ``.rrd`` files are read with
:func:`sitl.runtime.recording.read_recording`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.params import INPUT_NAMES, OUTPUT_NAMES
from model.units import RAD_PER_STEP
from tools._common import write_whole

__all__ = ["FlightLog", "VARIABLES", "read_flight_log", "write_csv", "to_model_units", "from_model_units"]

VARIABLES = INPUT_NAMES + OUTPUT_NAMES
"""The 18 variables of the contract, inputs first."""

# model unit per physical unit
_SCALE = {**{n: 1.0 for n in INPUT_NAMES},
          "x": 1e3, "y": 1e3, "z": 1e3, "vx": 1e3, "vy": 1e3, "vz": 1e3,
          "Bx": 1 / RAD_PER_STEP, "By": 1 / RAD_PER_STEP, "Bz": 1 / RAD_PER_STEP,
          "Wx": 1 / RAD_PER_STEP, "Wy": 1 / RAD_PER_STEP, "Wz": 1 / RAD_PER_STEP, "Wr": 1.0}


@dataclass
class FlightLog:
    """``t`` (s) and ``columns`` (name -> array, physical units); ``meta``: free text fields."""

    t: np.ndarray
    columns: dict[str, np.ndarray]
    meta: dict[str, str] = field(default_factory=dict)
    source: str = ""

    @property
    def name(self) -> str:
        """The experiment this log is, if known (``meta['experiment']``), else ''."""
        return self.meta.get("experiment", "")

    def __len__(self) -> int:
        return len(self.t)


def to_model_units(name: str, values: np.ndarray) -> np.ndarray:
    """A contract variable in the model's units (mm, mm/s, steps, steps/s, rpm, servo units)."""
    return np.asarray(values, float) * _SCALE[name]


def from_model_units(name: str, values: np.ndarray) -> np.ndarray:
    """The inverse of :func:`to_model_units`."""
    return np.asarray(values, float) / _SCALE[name]


def write_csv(path: str | Path, log: FlightLog) -> None:
    """Write ``log`` as CSV (17 significant digits: the numbers come back exactly)."""
    names = ["t"] + [n for n in VARIABLES if n in log.columns]
    data = np.column_stack([log.t] + [log.columns[n] for n in names[1:]])

    def write(fh) -> None:
        fh.write(",".join(names) + "\n")
        for row in data:
            fh.write(",".join(repr(float(v)) for v in row) + "\n")
        for key, value in log.meta.items():
            fh.write(f"# {key}: {value}\n")

    write_whole(Path(path), write, encoding="ascii")


def _read_meta(path: Path) -> dict[str, str]:
    meta = {}
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            lines = fh.readlines()
    except OSError:
        return meta
    for line in lines[1:]:
        s = line.strip()
        if s.startswith("#") and ":" in s:
            key, value = s[1:].split(":", 1)
            meta[key.strip()] = value.strip()
    return meta


def _read_csv(path: Path) -> FlightLog:
    try:
        from tools.import_log import read_log  # the Status Module reader: separators, comments, checks
    except ImportError:  # pragma: no cover - import-log ships with the tools
        read_log = _read_csv_plain
    names, data = read_log(path)
    cols = {n: data[:, k] for k, n in enumerate(names) if n in VARIABLES}
    return FlightLog(t=data[:, names.index("t")], columns=cols, meta=_read_meta(path), source=str(path))


def _read_csv_plain(path: Path):  # pragma: no cover - fallback only
    from sitl.runtime.participant import UserError

    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().lstrip("#%").split(",")
            data = np.loadtxt(fh, delimiter=",", comments=("#", "%"), ndmin=2)
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: not a CSV log ({exc})") from None
    names = [h.strip() for h in header]
    if "t" not in names or data.shape[1] != len(names):
        raise UserError(f"{path}: expected a header row with a 't' column and one value per column")
    return names, data


def _read_rrd(path: Path) -> FlightLog:
    from sitl.runtime.participant import UserError
    from sitl.runtime.recording import layout as L
    from sitl.runtime.recording import read_recording

    rec = read_recording(path)
    cols, t_ref = {}, None
    for name in VARIABLES:
        try:
            t, values = rec.series(name)
        except KeyError:
            continue
        if values.ndim != 1:
            raise UserError(f"{path}: {name} ({L.SERIES[name][0]}) is not one series")
        if np.isnan(values).all():  # a quantity the log had only part of (import-log fills the rest with NaN)
            continue
        if t_ref is None:
            t_ref = t
        elif len(t) != len(t_ref) or not np.allclose(t, t_ref, rtol=0, atol=1e-9):
            common, ia, ib = np.intersect1d(np.round(t_ref * 1e9).astype(np.int64),
                                            np.round(t * 1e9).astype(np.int64), return_indices=True)
            t_ref = common / 1e9
            cols = {k: v[ia] for k, v in cols.items()}
            values = values[ib]
        cols[name] = values
    if t_ref is None:
        raise UserError(f"{path}: no /inputs or /outputs time series (not a hero-sitl flight recording)")
    return FlightLog(t=np.asarray(t_ref, float), columns=cols, meta={}, source=str(path))


def read_flight_log(path: str | Path, name: str | None = None) -> FlightLog:
    """A CSV (Status Module / ``experiment`` output) or ``.rrd`` log; UserError if unreadable.

    ``name`` sets the experiment the log is (default: its ``# experiment:``
    comment, else the file name's stem).
    """
    from sitl.runtime.participant import UserError

    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file")
    if p.is_dir():
        raise UserError(f"{p}: is a directory, not a flight log")
    with open(p, "rb") as fh:
        magic = fh.read(4)
    log = _read_rrd(p) if p.suffix.lower() == ".rrd" or magic == b"RRF2" else _read_csv(p)
    if name:
        log.meta["experiment"] = name
    elif "experiment" not in log.meta:
        log.meta["experiment"] = p.stem
    return log
