"""``sitl-tools import-log FILE.csv``: a Status Module log as a Rerun recording.

The log is a header row of variable names, then one row per sample (the
source's MrLog.m / intLog.m input; the header may be commented with ``%`` or
``#``). Columns are separated by commas, semicolons, tabs or blanks. Column
``t`` (s) and the positions ``x y z`` (m) are required; any of ``spc spx spy
sph sth vx vy vz Bx By Bz Wx Wy Wz Wr`` are taken in the recording layout's
physical units (servo units, m/s, rad, rad/s, rpm); any other column is kept
as a time series under ``/log/<name>``. The result has the same layout as a
simulated flight (``sitl.runtime.recording.layout``): the same viewer blueprint, the
same ``sitl-tools plot`` figures, so real flights and simulations are compared
side by side.
"""

from __future__ import annotations

import argparse
import re
import uuid
from pathlib import Path

import numpy as np

from sitl.runtime.participant import UserError

__all__ = ["add_arguments", "run", "read_log", "import_log", "REQUIRED", "KNOWN"]

REQUIRED = ("t", "x", "y", "z")
KNOWN = ("t", "spc", "spx", "spy", "sph", "sth", "x", "y", "z", "vx", "vy", "vz",
         "Bx", "By", "Bz", "Wx", "Wy", "Wz", "Wr")
_CANONICAL = {name.lower(): name for name in KNOWN} | {"time": "t"}
_BATCH = 65536


def _split(line: str, sep: str | None) -> list[str]:
    return [f.strip() for f in (line.split(sep) if sep else line.split())]


def read_log(path) -> tuple[list[str], np.ndarray]:
    """(column names, data (rows x columns)) of a log; :class:`UserError` for anything malformed."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such file")
    if p.is_dir():
        raise UserError(f"{p}: is a directory, not a CSV log")
    try:
        text = p.read_text(encoding="utf-8-sig", errors="strict")
    except UnicodeDecodeError:
        raise UserError(f"{p}: not a text file (expected a CSV log)") from None
    except OSError as exc:
        raise UserError(f"{p}: cannot read ({exc.strerror or exc})") from None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), start=1) if line.strip()]
    if not lines:
        raise UserError(f"{p}: empty (expected a header row of variable names, then rows)")
    header_no, header = lines[0]
    header = header.strip().lstrip("%#").strip()
    sep = next((s for s in (",", ";", "\t") if s in header), None)
    raw = [h for h in _split(header, sep)]
    if sep is None and not raw:
        raise UserError(f"{p}: line {header_no}: no column names")
    names = []
    for h in raw:
        if not h:
            raise UserError(f"{p}: line {header_no}: an empty column name")
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_.^\-]*$", h):
            raise UserError(f"{p}: line {header_no}: {h!r} is not a variable name "
                            f"(the first row must name the columns)")
        names.append(_CANONICAL.get(h.lower(), h))
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f"{p}: column(s) {', '.join(dup)} appear more than once")
    missing = [r for r in REQUIRED if r not in names]
    if missing:
        raise UserError(f"{p}: missing required column(s) {', '.join(missing)} "
                        f"(required: {' '.join(REQUIRED)}; optional: {' '.join(k for k in KNOWN if k not in REQUIRED)})")
    rows = []
    for n, line in lines[1:]:
        if line.lstrip().startswith(("%", "#")):
            continue
        fields = _split(line, sep)
        if sep is not None and fields and fields[-1] == "" and len(fields) == len(names) + 1:
            fields = fields[:-1]  # a trailing separator
        if len(fields) != len(names):
            raise UserError(f"{p}: line {n}: {len(fields)} values for {len(names)} columns")
        try:
            rows.append([float(f) if f else float("nan") for f in fields])
        except ValueError:
            bad = next(f for f in fields if not _is_number(f))
            raise UserError(f"{p}: line {n}: {bad!r} is not a number") from None
    if not rows:
        raise UserError(f"{p}: a header but no data rows")
    data = np.asarray(rows, dtype=np.float64)
    t = data[:, names.index("t")]
    if not np.all(np.isfinite(t)):
        raise UserError(f"{p}: column t has a missing or non-finite value (line {_line_of(lines, np.flatnonzero(~np.isfinite(t))[0])})")
    back = np.flatnonzero(np.diff(t) < 0)
    if len(back):
        raise UserError(f"{p}: column t goes backwards at line {_line_of(lines, back[0] + 1)} "
                        f"({t[back[0]]:g} s then {t[back[0] + 1]:g} s)")
    return names, data


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return not text


def _line_of(lines, row: int) -> int:
    data_lines = [n for n, line in lines[1:] if not line.lstrip().startswith(("%", "#"))]
    return data_lines[int(row)]


def import_log(csv_path, out_path) -> tuple[int, list[str]]:
    """Write the log at ``csv_path`` as an .rrd at ``out_path``; returns (rows, columns)."""
    import rerun as rr

    from sitl.runtime.recording import emit
    from sitl.runtime.recording import layout as L
    from sitl.runtime.recording.recorder import check_output_path

    names, data = read_log(csv_path)
    out = check_output_path(out_path)
    col = {name: data[:, k] for k, name in enumerate(names)}
    n = len(data)
    time_ns = np.round(col["t"] * 1e9).astype(np.int64)
    rec = rr.RecordingStream(L.APPLICATION_ID, recording_id=uuid.uuid4())
    try:
        rec.save(str(out), default_blueprint=L.blueprint())
        rec.send_recording_name(f"log {Path(csv_path).name}")
        L.log_static(rec)
        zero, nan = np.zeros(n), np.full(n, np.nan)
        trail_last = None
        for s in range(0, n, _BATCH):
            sl = slice(s, min(n, s + _BATCH))
            idx = emit.time_indexes(time_ns[sl])
            for path, group in L.SERIES_GROUPS.items():  # a quantity the log has part of: NaN for the rest
                if any(n in col for n in group):
                    emit.send_scalars(rec, path, idx, np.column_stack([col.get(n, nan)[sl] for n in group]))
            for name in names:
                if name != "t" and name not in L.SERIES:
                    emit.send_scalars(rec, f"/log/{name}", idx, col[name][sl])
            pos = np.stack([col["x"][sl], col["y"][sl], col["z"][sl]], axis=1)
            emit.send_poses(rec, idx, pos, col.get("Bx", zero)[sl], col.get("By", zero)[sl],
                            col.get("Bz", zero)[sl])
            finite = np.all(np.isfinite(pos), axis=1)
            if finite.any():
                trail_last = emit.send_trail(rec, time_ns[sl][finite], pos[finite], trail_last)
        emit.send_text(rec, L.event_path("import"), [time_ns[0]],
                       [f"imported {Path(csv_path).name}: {n} rows, columns {' '.join(names)}"], ["INFO"])
        rec.flush(timeout_sec=60.0)
    finally:
        rec.disconnect()
    return n, names


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.csv", help="a Status Module log: a header row of names, then rows")
    parser.add_argument("--out", metavar="FILE.rrd", help="the recording to write (default: FILE.rrd)")


def run(args: argparse.Namespace) -> int:
    out = args.out or str(Path(args.file).with_suffix(".rrd"))
    if Path(out).resolve() == Path(args.file).resolve():
        raise UserError(f"--out {out}: would overwrite the log itself")
    n, names = import_log(args.file, out)
    print(f"{out}: {n} rows, {len(names)} columns ({' '.join(names)})")
    return 0
