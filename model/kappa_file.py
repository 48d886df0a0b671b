"""Gain-table files: what ``sitl-tools gains`` writes and ``--kappa-file`` loads.

Format (version 3): a NumPy ``.npz`` archive (``numpy.load(path)`` opens it;
no pickled objects) with these arrays:

========== ============ ==============================================================
key        shape/dtype  meaning
========== ============ ==============================================================
format     str          ``"hero-sitl kappa table"``
version    int          format version, 3 (2: no ``N``; 1: the 11-state ``seed`` law only; both read)
w360       int          steps per turn the yaws are counted in (4096)
yaws       (N,) int     tabulated yaws x9: 0..W360/2 by ``step``, always ending at W360/2
values     (N, 5, n)    K at each tabulated yaw (rows INPUT_NAMES, columns the law's design
                        states, ``states``); constant gains hold their average at every yaw
constant   (5, n) bool  the gains that do not depend on the yaw
parity     (5, n) int8  +1 even, -1 odd in the yaw, 0 constant
states     str          the design states, space-separated (n = 11 seed, 16 lqr, 20 lqi:
                        ``model.linear.design_layout``); absent in version 1 (11 states)
period_s   float        control period the gains were designed for (s)
params     str          JSON object: the HelicopterParams fields of the design model
Q, R       (n, n),      the LQR weights (their size names the law)
           (5, 5)
N          (n, 5)       the cross weight of the cost z'Qz + u'Ru + 2 z'Nu (the servo rate,
                        ``model.kappa.weights``); zeros when none (absent before version 3)
method     str          ``table`` (one Riccati solve per yaw) or ``exact`` (closed form)
step       int          the table step
rel_tol    float        tolerance of the constant/parity detection
========== ============ ==============================================================

K at a negative yaw is K at its opposite with odd gains negated; between
coarse samples (step > 1) K is interpolated linearly
(:meth:`model.kappa.GainTable.lookup`). :func:`load_kappa_file` validates all
of it and raises :class:`KappaFileError` (a ``ValueError``) naming what is wrong.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from model.kappa import TABLE_METHODS, GainTable, _sample_yaws
from model.linear import layout_of_size
from model.params import INPUT_NAMES, HelicopterParams
from model.units import W360

__all__ = ["KappaFile", "KappaFileError", "save_kappa_file", "load_kappa_file", "FORMAT", "VERSION",
           "compare_design"]

FORMAT = "hero-sitl kappa table"
VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
_KEYS = ("format", "version", "w360", "yaws", "values", "constant", "parity", "period_s", "params",
         "Q", "R", "method", "step", "rel_tol")


class KappaFileError(ValueError):
    """A gain-table file that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class KappaFile:
    """A gain table and what it was designed from."""

    table: GainTable
    params: HelicopterParams
    period_s: float
    Q: np.ndarray
    R: np.ndarray
    method: str
    step: int
    rel_tol: float = 1e-9
    N: np.ndarray | None = None


def save_kappa_file(path: str | Path, kf: KappaFile) -> None:
    """Write ``kf`` to ``path`` (format above). Writes to a temporary file, then renames."""
    path = Path(path)
    t = kf.table
    arrays = dict(
        format=np.array(FORMAT), version=np.array(VERSION), w360=np.array(W360),
        states=np.array(" ".join(layout_of_size(np.asarray(kf.Q).shape[0]).names)),
        yaws=np.asarray(t.yaws, np.int64), values=np.asarray(t.values, float),
        constant=np.asarray(t.constant, bool), parity=np.asarray(t.parity, np.int8),
        period_s=np.array(float(kf.period_s)), params=np.array(json.dumps(asdict(kf.params))),
        Q=np.asarray(kf.Q, float), R=np.asarray(kf.R, float), method=np.array(kf.method),
        step=np.array(int(kf.step)), rel_tol=np.array(float(kf.rel_tol)),
        N=np.zeros((np.asarray(kf.Q).shape[0], 5)) if kf.N is None else np.asarray(kf.N, float),
    )
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    tmp.replace(path)


def _scalar(data, key, kind, where):
    a = data[key]
    if a.shape != ():
        raise KappaFileError(f"{where}: {key!r} must be a scalar, got shape {a.shape}")
    value = a.item()
    if kind is str:
        if not isinstance(value, str):
            raise KappaFileError(f"{where}: {key!r} must be text")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise KappaFileError(f"{where}: {key!r} must be an integer, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise KappaFileError(f"{where}: {key!r} must be a finite number, got {value!r}")
    return float(value)


def _array(data, key, shape, where):
    a = data[key]
    if a.shape != shape:
        raise KappaFileError(f"{where}: {key!r} has shape {a.shape}, expected {shape}")
    return a


def load_kappa_file(path: str | Path, *, verify: bool = True) -> KappaFile:
    """Read and validate a gain-table file.

    Checks the format and version, every array's shape and type, that the
    yaws are those of the step, that the values are finite, that constants
    are constant and parities are -1/0/+1 exactly where the gains vary, and
    that the design metadata is valid. With ``verify`` it also re-solves the
    LQR of the stored design and requires the table to agree (1e-6 of each
    row's largest gain) -- at every tabulated yaw and its opposite through the
    closed form when Q is rotation-invariant, else by Riccati solves at four
    tabulated yaws and their opposites: a table edited by hand, or
    mislabelled, is refused.
    """
    path = Path(path)
    where = str(path)
    try:
        if not path.is_dir() and path.exists() and not zipfile.is_zipfile(path):
            raise KappaFileError(f"{where}: not a .npz archive (a gain table is written by sitl-tools gains)")
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in _KEYS if k not in npz.files]
            if "format" in npz.files and npz["format"].shape == () and str(npz["format"]) != FORMAT:
                raise KappaFileError(f"{where}: not a hero-sitl gain table (format {str(npz['format'])!r})")
            if missing:
                raise KappaFileError(f"{where}: not a hero-sitl gain table (missing {', '.join(missing)})")
            data = {k: npz[k] for k in _KEYS}
            data["N"] = npz["N"] if "N" in npz.files else None
            states_text = str(npz["states"]) if "states" in npz.files and npz["states"].shape == () else None
    except KappaFileError:
        raise
    except FileNotFoundError:
        raise KappaFileError(f"{where}: no such file") from None
    except IsADirectoryError:
        raise KappaFileError(f"{where}: is a directory, not a gain table") from None
    except OSError as exc:
        raise KappaFileError(f"{where}: cannot read: {exc.strerror or exc}") from None
    except (ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise KappaFileError(f"{where}: not a valid .npz gain table ({exc})") from None

    version = _scalar(data, "version", int, where)
    if version not in READABLE_VERSIONS:
        raise KappaFileError(f"{where}: format version {version}; this sitl-tools reads versions "
                             f"{', '.join(map(str, READABLE_VERSIONS))}")
    Q_shape = data["Q"].shape
    try:
        layout = layout_of_size(Q_shape[0] if len(Q_shape) == 2 else -1)
    except ValueError as exc:
        raise KappaFileError(f"{where}: 'Q' has shape {Q_shape}: {exc}") from None
    if version == 1 and layout.law != "seed":
        raise KappaFileError(f"{where}: a version 1 table holds the 11-state seed law, its Q has shape {Q_shape}")
    if version >= 2 and states_text != " ".join(layout.names):
        raise KappaFileError(f"{where}: 'states' must name the {layout.law} law's design states "
                             f"({' '.join(layout.names)}), got {states_text!r}")
    n = layout.size
    states = layout.names
    w360 = _scalar(data, "w360", int, where)
    if w360 != W360:
        raise KappaFileError(f"{where}: yaws counted in {w360} steps per turn, the model uses {W360}")
    step = _scalar(data, "step", int, where)
    try:
        expected = _sample_yaws(step)
    except ValueError as exc:
        raise KappaFileError(f"{where}: {exc}") from None
    yaws = _array(data, "yaws", expected.shape, where)
    if not np.issubdtype(yaws.dtype, np.integer) or not np.array_equal(yaws, expected):
        raise KappaFileError(f"{where}: 'yaws' are not 0..{W360 // 2} in steps of {step}")
    values = _array(data, "values", (len(expected), 5, n), where)
    if not np.issubdtype(values.dtype, np.floating) or not np.all(np.isfinite(values)):
        raise KappaFileError(f"{where}: 'values' must be finite floating-point gains")
    constant = _array(data, "constant", (5, n), where)
    if constant.dtype != bool:
        raise KappaFileError(f"{where}: 'constant' must be booleans")
    parity = _array(data, "parity", (5, n), where)
    if not np.issubdtype(parity.dtype, np.integer) or not np.all(np.isin(parity, (-1, 0, 1))):
        raise KappaFileError(f"{where}: 'parity' must be -1, 0 or +1")
    if not np.array_equal(parity == 0, constant):
        bad = [f"K[{INPUT_NAMES[i]},{states[j]}]"
               for i, j in zip(*np.nonzero((parity == 0) != constant))]
        raise KappaFileError(f"{where}: parity 0 must mark exactly the constant gains ({', '.join(bad)})")
    if np.any(np.ptp(values[:, constant], axis=0) != 0):
        raise KappaFileError(f"{where}: gains marked constant vary with the yaw")
    period_s = _scalar(data, "period_s", float, where)
    if period_s <= 0:
        raise KappaFileError(f"{where}: 'period_s' must be > 0, got {period_s}")
    method = _scalar(data, "method", str, where)
    if method not in TABLE_METHODS:
        raise KappaFileError(f"{where}: 'method' must be one of {TABLE_METHODS}, got {method!r}")
    rel_tol = _scalar(data, "rel_tol", float, where)
    try:
        raw = json.loads(_scalar(data, "params", str, where))
        known = {f.name for f in fields(HelicopterParams)}
        if not isinstance(raw, dict) or set(raw) - known:
            raise ValueError(f"unknown keys {sorted(set(raw) - known) if isinstance(raw, dict) else raw!r}")
        params = HelicopterParams(**raw)
    except (ValueError, TypeError) as exc:
        raise KappaFileError(f"{where}: bad design parameters: {exc}") from None
    Q = np.array(_array(data, "Q", (n, n), where), dtype=float)
    R = np.array(_array(data, "R", (5, 5), where), dtype=float)
    for name, W in (("Q", Q), ("R", R)):
        if not np.all(np.isfinite(W)) or not np.allclose(W, W.T, rtol=0, atol=0):
            raise KappaFileError(f"{where}: {name!r} must be a finite symmetric matrix")
    N = None
    if version >= 3:
        if data["N"] is None:
            raise KappaFileError(f"{where}: not a hero-sitl gain table (missing N)")
        N = np.array(_array(data, "N", (n, 5), where), dtype=float)
        if not np.all(np.isfinite(N)):
            raise KappaFileError(f"{where}: 'N' must be finite")
        if not N.any():
            N = None
    table = GainTable(yaws=np.array(yaws, dtype=np.int64), values=np.array(values, dtype=float),
                      constant=np.array(constant), parity=np.array(parity, dtype=int))
    kf = KappaFile(table=table, params=params, period_s=period_s, Q=Q, R=R, method=method, step=step,
                   rel_tol=rel_tol, N=N)
    if verify:
        _verify(kf, where)
    return kf


def _verify(kf: KappaFile, where: str) -> None:
    from model.linear import design_ab
    from model.lqr import lqr_gain

    from model.kappa import ExactKappa, SymmetryError

    t = kf.table
    layout = layout_of_size(kf.Q.shape[0])
    states = layout.names
    try:
        exact = ExactKappa(kf.params, kf.period_s, kf.Q, kf.R, N=kf.N)
    except SymmetryError:
        exact = None
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise KappaFileError(f"{where}: its design (params, period, Q, R) has no LQR solution: {exc}") from None
    if exact is not None:  # rotation-invariant Q: check every entry against the closed form
        yaws = np.asarray(t.yaws)
        for sign in (1, -1):
            K = exact.gains(sign * yaws)
            got = t.values if sign > 0 else np.where(t.parity < 0, -t.values, t.values)
            scale = np.max(np.abs(K), axis=(0, 2))[None, :, None]
            err = np.abs(got - K) / np.where(scale > 0, scale, 1.0)
            if err.max() > 1e-6:
                k, i, j = np.unravel_index(int(np.argmax(err)), err.shape)
                raise KappaFileError(
                    f"{where}: the table is not the LQR of its own design: at yaw {sign * int(yaws[k])} "
                    f"K[{INPUT_NAMES[i]},{states[j]}] is {got[k, i, j]:.6g}, the design gives "
                    f"{K[k, i, j]:.6g}")
        return
    picks = sorted({int(t.yaws[k]) for k in np.linspace(1, len(t.yaws) - 2, 4).round().astype(int)})
    for yaw in [y for p in picks for y in (p, -p)]:
        try:
            K = lqr_gain(*design_ab(kf.params, kf.period_s, float(yaw), layout.law), kf.Q, kf.R, kf.N)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise KappaFileError(f"{where}: its design (params, period, Q, R) has no LQR solution: {exc}") from None
        got = t.lookup(yaw)
        scale = np.max(np.abs(K), axis=1, keepdims=True)
        err = np.abs(got - K) / np.where(scale > 0, scale, 1.0)
        if err.max() > 1e-6:
            i, j = np.unravel_index(int(np.argmax(err)), err.shape)
            raise KappaFileError(
                f"{where}: the table is not the LQR of its own design: at yaw {yaw} "
                f"K[{INPUT_NAMES[i]},{states[j]}] is {got[i, j]:.6g}, the design gives {K[i, j]:.6g}")


def compare_design(kf: KappaFile, params: HelicopterParams, period_s: float,
                   Q: np.ndarray | None = None, R: np.ndarray | None = None,
                   N: np.ndarray | None = None) -> dict[str, list[str]]:
    """What differs between the file's design and a configuration.

    Returns ``{"law": [...], "period": [...], "params": [...], "weights": [...]}``, each a
    list of human-readable differences (empty lists: same design). ``law`` (the
    size of ``Q`` names it) is a table for another control law's states: its
    weights are then not compared.
    """
    out: dict[str, list[str]] = {"law": [], "period": [], "params": [], "weights": []}
    if Q is not None and np.shape(Q) != np.shape(kf.Q):
        out["law"].append(f"a table of the {layout_of_size(kf.Q.shape[0]).law} law, the configuration flies "
                          f"the {layout_of_size(np.shape(Q)[0]).law} law")
        Q = R = N = None
    if not math.isclose(kf.period_s, period_s, rel_tol=1e-9):
        out["period"].append(f"designed for a {kf.period_s * 1e3:g} ms period, running at {period_s * 1e3:g} ms")
    for f in fields(HelicopterParams):
        a, b = getattr(kf.params, f.name), getattr(params, f.name)
        if not math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0):
            out["params"].append(f"{f.name} {a:g} (table) vs {b:g}")
    for name, mine, theirs in (("q", kf.Q, Q), ("r", kf.R, R)):
        if theirs is not None and not np.allclose(mine, theirs, rtol=1e-12, atol=0.0):
            out["weights"].append(f"{name} differs")
    if Q is not None:  # the cross weight (the servo rate) of the configuration's design
        mine = np.zeros((kf.Q.shape[0], 5)) if kf.N is None else kf.N
        theirs = np.zeros_like(mine) if N is None else N
        if mine.shape != theirs.shape or not np.allclose(mine, theirs, rtol=1e-12, atol=0.0):
            out["weights"].append("rate differs")
    return out
