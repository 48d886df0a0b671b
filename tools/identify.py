"""``sitl-tools identify LOG...``: the model's parameters from flight logs, by least squares.

Section 4.4.2 of the source proposes eight experiments and leaves the
arithmetic to the reader. Here every step equation of the model
(``model-notes.md``) that carries unknown parameters is linear in them once
the logged states and inputs are known, so each is one linear least-squares
problem over *all* the logs given (an experiment only makes its regressors
vary; any airborne data obeys the equations):

========================  =======================================================  ==============
equation (model units)     unknowns                                                 reported
========================  =======================================================  ==============
rotor (Ec 4.4.1)           Wr' - Wr = k1 sth - (k2/E1^2) Wr^2 spc                   k1, k2 (E1 known)
vertical (Ec 4.4.2)        vz' - vz = (E3/E2) g T spc Wr' / max(spc) - g T          E3/E2
                             - drag (vz - wind_z) T
cyclic (Ec 4.4.4)          Wx = (E4x/E5x) spx,  Wy = (E4y/E5y) spy                  the ratios
yaw (Ec 4.4.5)             Wz' - Wz = (b1 Wr'(spc - E7) + b3 (sph - E8)) W360 T     E9 = b3 max(sph),
                                                                                     k3 = E9/(b1 max(spc) E6)
lateral (Ec 4.4.11-12)     heading-frame a_y + 2 pi g Bx/W360 = c0 - s sph           k4 = c0/(s max(sph)),
                           (with - drag (v - wind) on both horizontal axes)         E10 = g/c0, drag_per_s
hover (Ecs II.2)           the averages of spc, sph, sth and Wr in the hover log     E7, E8, sth^h, E6
========================  =======================================================  ==============

The drag on the airspeed (``drag_per_s``, an addition to the source's model)
needs the wind the flight was flown in: ``--wind SPEED FROM`` (m/s, degrees it
blows from; default calm air) -- any flight with some horizontal speed
identifies it, a flight in a known wind too.

The inputs in the logs are the commanded ones; the equations need the ones
the servos applied, rebuilt with the servo lag. The lag is estimated from
the logs (:func:`estimate_lag`: the roll and pitch rates follow the applied
cyclic at once, so the lag that best rebuilds it from the commands is the
servos'; a profile likelihood with its standard error), or given with
``--servo-alpha``; logs that cannot tell it (no cyclic excitation) are an
error, not a silent default. Equations with a difference of a
measured state are summed within windows of ``--window`` seconds (one free
offset per window) rather than differenced: the sensor noise then enters once
per sample instead of twice, and slow drifts stay bounded. Each estimate comes
with its standard error (residual variance times the regressors' inverse
normal matrix; derived quantities by the delta method). Without a hover log,
E7 and E8 are also fitted in the yaw equation and E6 follows from the lift
balance.

Then the hover equations judge the set, as the source asks: lift balance
E2 = E7 E3 E6 / max(spc), tail neutral k4 = E8 / max(sph), and the throttle
at hover sth^h = k2/k1 (E6/E1)^2 E7 against the measured one. The proposed
correction changes the identified values as little as their uncertainties
allow so that all three hold exactly (least squares on the logarithms,
weighted by the inverse variances, under the three linear constraints); the
source's rule -- keep E6, E7, E8 and recompute E2 and k4 -- is its limit when
the hover averages are the most certain values, and ``--correction source``
applies it literally. A hover equation missed by more than four standard
errors is reported: the data and the model disagree there.

A residual check (:func:`residual_check`) then says how much of each
equation's signal in the logs the raw fit and the proposed set leave
unexplained. The proposed set is *inconsistent* when a hover equation is
missed by more than four standard errors or when it explains an equation
clearly worse than the raw fit; then ``--out`` writes nothing, the raw fit
and the violation are printed and the tool exits 1 -- unless ``--force``.

The configuration written (``--out FILE.toml``, a ``[model]`` section that
``sitl --config`` loads) keeps E1, E5x, E5y, E3, the input ranges and g of
the base configuration, writes the servo lag identified (or given) and sets E2 = E3 / (E3/E2), E4x, E4y =
ratio * E5x, E5y; E10 is replaced by its estimate only with ``--fit-e10``
(otherwise the source's value is kept, as it recommends).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field, fields, replace

import numpy as np

from model.params import INPUT_NAMES, SERVO_ALPHA_MIN, HelicopterParams
from model.units import RAD_PER_STEP, W360
from tools._common import positive
from tools.flightlog import FlightLog, read_flight_log, to_model_units

__all__ = ["add_arguments", "run", "identify", "Identification", "Estimate", "IDENTIFIED",
           "model_toml", "estimate_lag", "residual_check", "RESIDUAL_WARN"]

IDENTIFIED = ("E6", "E7", "E8", "k1", "k2", "E3/E2", "E4x/E5x", "E4y/E5y", "E9", "k3", "k4")
"""What the issue asks for, in its order (E10 is estimated too, see ``--fit-e10``; and the drag, ``drag_per_s``)."""

_INPUTS = {n: i for i, n in enumerate(INPUT_NAMES)}


@dataclass(frozen=True)
class Estimate:
    """A value with its standard error, where it came from, and how many samples."""

    value: float
    se: float
    source: str
    samples: int = 0

    @property
    def rel_se(self) -> float:
        return abs(self.se / self.value) if self.value else math.inf


@dataclass
class Identification:
    """What :func:`identify` found: raw ``estimates``, the ``corrected`` set, the hover check."""

    estimates: dict[str, Estimate]
    corrected: dict[str, float]
    hover_raw: dict[str, float]
    hover_z: dict[str, float]
    params: HelicopterParams
    notes: list[str] = field(default_factory=list)
    logs: list[str] = field(default_factory=list)
    correction: str = "weighted"
    servo_alpha: float = 0.5
    residuals: dict[str, float] = field(default_factory=dict)  # of the proposed set (residual_check)
    raw_residuals: dict[str, float] = field(default_factory=dict)  # of the raw fit

    def inconsistencies(self, z_max: float = 4.0) -> list[str]:
        """What makes the proposed set one the tool cannot vouch for (``run`` then writes nothing)."""
        out = [f"the {k} hover equation is missed by {v:.1f} standard errors: the data and the "
               f"model disagree there" for k, v in self.hover_z.items() if abs(v) > z_max]
        for name, r in self.residuals.items():
            raw = self.raw_residuals.get(name, math.nan)
            if r > RESIDUAL_WARN:
                out.append(f"the model does not explain the {name} equation of the logs: the proposed set "
                           f"leaves {100 * r:.1f} % of its signal unexplained beyond the sensor noise (raw fit "
                           f"{100 * raw:.1f} %; more than {100 * RESIDUAL_WARN:g} % is a model or lag that "
                           "does not fit)")
            elif r > max(RESIDUAL_EXCESS * raw, raw + 0.01):
                out.append(f"the proposed set explains the {name} equation worse than the raw fit: "
                           f"{100 * r:.1f} % of the signal unexplained, against {100 * raw:.1f} %")
        return out

    def warnings(self, z_max: float = 4.0) -> list[str]:
        return self.inconsistencies(z_max)


# -- data preparation -------------------------------------------------------------------------------

@dataclass
class _Segment:
    """A contiguous airborne stretch of one log, model units; ``ua`` the applied inputs."""

    log: str
    experiment: str
    y: dict[str, np.ndarray]
    ua: np.ndarray  # (n, 5)
    valid: np.ndarray  # rows whose applied inputs are reliable and that are airborne
    u: np.ndarray  # (n, 5) the commanded inputs (the applied ones are rebuilt from them)


def _applied(u: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Applied inputs from commanded ones through the lag; rows valid once a restart has settled."""
    n = len(u)
    ua = np.empty_like(u)
    valid = np.zeros(n, bool)
    burn = 0 if alpha >= 1.0 else int(math.ceil(math.log(1e-12) / math.log(1.0 - alpha)))
    prev, since = None, 0
    for k in range(n):
        row = u[k]
        if not np.all(np.isfinite(row)):
            ua[k] = np.nan
            prev, since = None, 0
            continue
        if prev is None:
            # unknown servo positions: start from the command, trust the rows once the lag has
            # forgotten the guess ((1 - alpha)^burn < 1e-12)
            prev, since = row.copy(), 0
        else:
            prev = prev + alpha * (row - prev)
            since += 1
        ua[k] = prev
        valid[k] = since >= burn
    return ua, valid


def _segments(log: FlightLog, period_s: float, alpha: float, min_height_mm: float) -> list[_Segment]:
    from sitl.runtime.participant import UserError

    if len(log) < 3:
        raise UserError(f"{log.source}: {len(log)} rows: too short to identify anything")
    dt = np.diff(log.t)
    med = float(np.median(dt))
    if not math.isclose(med, period_s, rel_tol=0.01):
        raise UserError(f"{log.source}: sampled every {med * 1e3:.3g} ms, the model's period is "
                        f"{period_s * 1e3:g} ms (--period): the discrete parameters k1, k2 are per period")
    missing = [n for n in INPUT_NAMES if n not in log.columns]
    if missing:
        raise UserError(f"{log.source}: no input column(s) {', '.join(missing)}: the identification needs "
                        "the commanded inputs spc spx spy sph sth")
    u = np.column_stack([log.columns[n] for n in INPUT_NAMES])
    y = {n: to_model_units(n, v) for n, v in log.columns.items() if n not in INPUT_NAMES}
    # a gap in time (a dropped row) breaks the chain of steps: cut there
    breaks = np.flatnonzero(np.abs(dt - period_s) > 0.25 * period_s) + 1
    out = []
    for lo, hi in zip(np.r_[0, breaks], np.r_[breaks, len(log)]):
        if hi - lo < 3:
            continue
        ua, valid = _applied(u[lo:hi], alpha)
        yy = {n: v[lo:hi] for n, v in y.items()}
        if "z" in yy:
            valid &= np.nan_to_num(yy["z"], nan=-np.inf) > min_height_mm
        out.append(_Segment(log.source, log.name, yy, ua, valid, u[lo:hi]))
    return out


def _windows(valid: np.ndarray, size: int):
    """Index arrays of runs of valid rows, cut into windows of at most ``size`` rows."""
    idx = np.flatnonzero(valid)
    if len(idx) == 0:
        return
    runs = np.split(idx, np.flatnonzero(np.diff(idx) != 1) + 1)
    for run in runs:
        for s in range(0, len(run), size):
            w = run[s:s + size]
            if len(w) >= 3:
                yield w


class _Stack:
    """Rows of an integrated regression: per window, y - known = offset + cumsum(phi) theta."""

    def __init__(self, p: int) -> None:
        self.p, self.Y, self.X, self.windows = p, [], [], 0

    def add(self, level: np.ndarray, known: np.ndarray, phi: np.ndarray) -> None:
        """``level`` (m,), ``known`` (m,), ``phi`` (m, p): row j's increment is known[j] + phi[j] theta
        (row 0's is not used); the window's offset is eliminated by centring."""
        if len(level) < 3:
            return
        inc_known = np.concatenate([[0.0], np.cumsum(known[1:])])
        inc_phi = np.vstack([np.zeros((1, self.p)), np.cumsum(phi[1:], axis=0)])
        y = level - inc_known
        ok = np.isfinite(y) & np.all(np.isfinite(inc_phi), axis=1)
        if ok.sum() < 3:
            return
        y, X = y[ok], inc_phi[ok]
        self.Y.append(y - y.mean())
        self.X.append(X - X.mean(axis=0))
        self.windows += 1

    def add_direct(self, y: np.ndarray, X: np.ndarray) -> None:
        ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
        self.Y.append(y[ok])
        self.X.append(X[ok])

    def solve(self, what: str):
        """(theta, covariance, samples) or None when there is nothing to fit."""
        if not self.Y:
            return None
        Y, X = np.concatenate(self.Y), np.vstack(self.X)
        n = len(Y)
        dof = n - self.p - self.windows
        if dof < 3:
            return None
        scale = np.max(np.abs(X), axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        Xs = X / scale
        theta_s, *_ = np.linalg.lstsq(Xs, Y, rcond=None)
        resid = Y - Xs @ theta_s
        s2 = float(resid @ resid) / dof
        XtX = Xs.T @ Xs
        if np.linalg.cond(XtX) > 1e14:
            raise _Unidentifiable(what)
        inv = np.linalg.inv(XtX)
        cov = s2 * inv
        if self.windows >= 10:
            # Noise inside the summed regressors makes the residuals of one window correlated:
            # the cluster-robust (sandwich) covariance over windows stays honest then.
            meat = np.zeros_like(XtX)
            start = 0
            for y_w in self.Y:
                stop = start + len(y_w)
                g = Xs[start:stop].T @ resid[start:stop]
                meat += np.outer(g, g)
                start = stop
            G = len(self.Y)
            cov = G / (G - 1) * inv @ meat @ inv
        cov = cov / np.outer(scale, scale)
        return theta_s / scale, cov, n


class _Unidentifiable(Exception):
    pass


# -- the estimators ---------------------------------------------------------------------------------

def _need(seg: _Segment, *names) -> bool:
    return all(n in seg.y for n in names)


def _rotor(segs, window):
    st = _Stack(2)
    for s in segs:
        if not _need(s, "Wr"):
            continue
        Wr = s.y["Wr"]
        sth, spc = s.ua[:, _INPUTS["sth"]], s.ua[:, _INPUTS["spc"]]
        prev = np.r_[np.nan, Wr[:-1]]
        phi = np.column_stack([sth, -prev * prev * spc])
        for w in _windows(s.valid, window):
            st.add(Wr[w], np.zeros(len(w)), phi[w])
    return st.solve("rotor")


def _previous(x: np.ndarray) -> np.ndarray:
    return np.r_[np.nan, x[:-1]]


def _vertical(segs, window, p: HelicopterParams, T, wind_mm_s):
    st = _Stack(2)
    gT = p.gravity * T
    for s in segs:
        if not _need(s, "vz", "Wr"):
            continue
        phi = np.column_stack([gT / p.spc_max * s.ua[:, _INPUTS["spc"]] * s.y["Wr"],
                               -T * (_previous(s.y["vz"]) - wind_mm_s[2])])
        for w in _windows(s.valid, window):
            st.add(s.y["vz"][w], np.full(len(w), -gT), phi[w])
    return st.solve("vertical")


def _cyclic(segs, axis: str):
    st = _Stack(1)
    rate, stick = ("Wx", "spx") if axis == "x" else ("Wy", "spy")
    for s in segs:
        if not _need(s, rate):
            continue
        v = s.valid
        st.add_direct(s.y[rate][v], s.ua[v, _INPUTS[stick]][:, None])
    return st.solve(f"cyclic {axis}")


def _yaw(segs, window, p: HelicopterParams, T, E7=None, E8=None):
    free = E7 is None
    st = _Stack(4 if free else 2)
    c = W360 * T
    for s in segs:
        if not _need(s, "Wz", "Wr"):
            continue
        Wr = s.y["Wr"]
        spc, sph = s.ua[:, _INPUTS["spc"]], s.ua[:, _INPUTS["sph"]]
        if free:
            phi = c * np.column_stack([Wr * spc, Wr, sph, np.ones_like(sph)])
        else:
            phi = c * np.column_stack([Wr * (spc - E7), sph - E8])
        for w in _windows(s.valid, window):
            st.add(s.y["Wz"][w], np.zeros(len(w)), phi[w])
    return st.solve("yaw")


def _lateral(segs, window, p: HelicopterParams, T, wind_mm_s):
    st = _Stack(3)
    g = p.gravity
    for s in segs:
        if not _need(s, "vx", "vy", "Bx", "By", "Bz"):
            continue
        psi = s.y["Bz"] * RAD_PER_STEP
        cy, sy = np.cos(psi), np.sin(psi)
        axh = RAD_PER_STEP * g * s.y["By"]
        ayk = -RAD_PER_STEP * g * s.y["Bx"]  # the part of a_y^HCS the roll explains
        sph = s.ua[:, _INPUTS["sph"]]
        # v' - v = T R(Bz') [axh, ayk + c0 - s sph]
        known_x, known_y = T * (cy * axh - sy * ayk), T * (sy * axh + cy * ayk)
        drag_x = -(_previous(s.y["vx"]) - wind_mm_s[0])
        drag_y = -(_previous(s.y["vy"]) - wind_mm_s[1])
        phi_x = T * np.column_stack([-sy, sy * sph, drag_x])
        phi_y = T * np.column_stack([cy, -cy * sph, drag_y])
        for w in _windows(s.valid, window):
            st.add(s.y["vx"][w], known_x[w], phi_x[w])
            st.add(s.y["vy"][w], known_y[w], phi_y[w])
    return st.solve("lateral")


LAG_GRID = np.round(np.arange(0.05, 1.0 + 1e-9, 0.025), 3)
"""The servo lags tried first when the logs are asked for theirs (then refined between neighbours)."""
LAG_MAX_REL_SE = 0.05
"""A servo lag estimated less precisely than this (relative standard error) is not an estimate."""


def _lagged(u: np.ndarray, alpha: float) -> np.ndarray:
    """One commanded input column through the lag, as :func:`_applied` (vectorised when it is finite)."""
    if not np.all(np.isfinite(u)):
        return _applied(u[:, None], alpha)[0][:, 0]
    from scipy.signal import lfilter

    return lfilter([alpha], [1.0, alpha - 1.0], u, zi=[(1.0 - alpha) * u[0]])[0]


def _lag_objective(segs, alpha: float) -> float:
    """-2 log-likelihood (up to a constant) of the cyclic equations Wx = r spx_a, Wy = r spy_a
    with the applied inputs rebuilt through a lag ``alpha``, on rows valid for every candidate."""
    total = 0.0
    for rate, stick in (("Wx", _INPUTS["spx"]), ("Wy", _INPUTS["spy"])):
        ys, xs = [], []
        for sg in segs:
            if rate in sg.y:
                ua = _lagged(sg.u[:, stick], alpha)
                v = sg.valid & np.isfinite(sg.y[rate])
                ys.append(sg.y[rate][v])
                xs.append(ua[v])
        if not ys:
            continue
        y, x = np.concatenate(ys), np.concatenate(xs)
        if len(y) < 10 or not x @ x > 0:
            continue
        r = y - (x @ y) / (x @ x) * x
        total += len(y) * math.log(max(float(r @ r) / len(y), 1e-300))
    return total


def estimate_lag(logs, period_s: float, min_height_mm: float) -> Estimate:
    """The servo lag that best explains the roll and pitch rates the cyclic sets (Ec 4.4.4).

    Wx and Wy follow the *applied* cyclic at once, so the lag that rebuilds
    the applied inputs from the commanded ones best is the servos' (a
    profile likelihood over alpha, on the same rows for every candidate:
    those valid for the slowest). Its standard error comes from the
    curvature of the profile. Raises UserError when the logs cannot tell it:
    no cyclic excitation, or a profile too flat to give it within
    LAG_MAX_REL_SE.
    """
    from scipy.optimize import minimize_scalar

    from sitl.runtime.participant import UserError

    slowest = float(LAG_GRID[0])
    segs = [sg for log in logs for sg in _segments(log, period_s, slowest, min_height_mm)]
    if not any(("Wx" in sg.y or "Wy" in sg.y) and sg.valid.any() for sg in segs):
        raise UserError("the logs cannot tell the servo lag: no roll or pitch rate (Wx, Wy) in them; "
                        "fly the cyclic experiment, or give --servo-alpha")
    values = [_lag_objective(segs, float(a)) for a in LAG_GRID]
    k = int(np.argmin(values))
    lo, hi = float(LAG_GRID[max(0, k - 1)]), float(LAG_GRID[min(len(LAG_GRID) - 1, k + 1)])
    best = minimize_scalar(lambda a: _lag_objective(segs, a), bounds=(lo, hi), method="bounded",
                           options={"xatol": 1e-10})
    alpha = min(1.0, float(best.x))
    h = max(1e-4, 1e-3 * alpha)
    f0 = _lag_objective(segs, alpha)
    fm = _lag_objective(segs, alpha - h)
    fp = _lag_objective(segs, min(1.0, alpha + h)) if alpha + h <= 1.0 else fm
    curvature = (fp - 2 * f0 + fm) / (h * h)
    se = math.sqrt(2.0 / curvature) if curvature > 0 else math.inf
    samples = sum(int(sg.valid.sum()) for sg in segs)
    if not se <= LAG_MAX_REL_SE * alpha:
        raise UserError(f"the logs cannot tell the servo lag: the best fit is alpha {alpha:.3g} but its "
                        f"standard error is {se:.2g} (more than {100 * LAG_MAX_REL_SE:g} %); fly the cyclic "
                        "experiment (its doublets show the lag), or give --servo-alpha")
    return Estimate(alpha, se, "cyclic (lag)", samples)


RESIDUAL_WARN = 0.05
"""A set that leaves more than this fraction of an equation's signal (rms, beyond the sensor noise)
unexplained does not fit the logs (measured: the true model leaves about 2 % with typical noise; a
servo lag 0.5 given for a true 0.35 leaves 14 % of the cyclic)."""
RESIDUAL_EXCESS = 1.2
"""A proposed set whose residual is this many times the raw fit's (and a point more) is inconsistent."""


def _decayed_sum(forcing: np.ndarray, decay: float) -> np.ndarray:
    """q_i = decay q_(i-1) + forcing_i from q_(-1) = 0 (a cumulative sum that forgets)."""
    from scipy.signal import lfilter

    return lfilter([1.0], [1.0, -decay], forcing)


def residual_check(logs, params: HelicopterParams, period_s: float, window_s: float = 10.0,
                   min_height_m: float = 0.5,
                   wind_mm_s: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict[str, float]:
    """How much of the logs the model ``params`` leaves unexplained, per equation.

    For the rotor, vertical (with the drag on the airspeed in ``wind_mm_s``)
    and yaw equations the logged level (Wr, vz, Wz) is compared, over windows of ``window_s``, with the sum of the increments
    the model predicts from the logged states and the applied inputs (rebuilt
    with ``params.servo_alpha``; the vertical with the drag in ``wind_mm_s``,
    model frame, mm/s); for the cyclic, the rates Wx, Wy with the
    ones the applied cyclic sets. Returns, per equation, the rms of the
    residual over the rms of the signal (both centred per window, pooled over
    all logs), each with the white sensor noise taken out (estimated from
    the residual's successive differences: a model error is smooth, noise is
    not): 0 is a model that explains all but the noise, 1 explains nothing;
    NaN for an equation the logs do not excite (signal rms under twice the noise's).
    """
    p, T = params, period_s
    window = max(3, round(window_s / T))
    segs = [sg for log in logs for sg in _segments(log, T, p.servo_alpha, min_height_m * 1e3)]
    g = p.gravity
    sums: dict[str, list[float]] = {}

    def add(name, res, sig):
        # white sensor noise is in both: half the mean square of successive differences of the
        # residual estimates it (a model error is smooth), and it is taken out of both
        ok = np.isfinite(res) & np.isfinite(sig)
        res, sig = res[ok], sig[ok]
        if len(res) < 3:
            return
        acc = sums.setdefault(name, [0.0, 0.0, 0.0])
        dr = np.diff(res)
        acc[0] += float(res @ res)
        acc[1] += float(sig @ sig)
        acc[2] += 0.5 * float(dr @ dr) * len(res) / len(dr)

    for sg in segs:
        ua, y = sg.ua, sg.y
        spc, spx, spy, sph, sth = (ua[:, i] for i in range(5))
        inc = {}
        if "Wr" in y:
            Wr = y["Wr"]
            prev = np.r_[np.nan, Wr[:-1]]
            inc["rotor"] = ("Wr", p.k1 * sth - p.k2 * (prev / p.E1) ** 2 * spc, 1.0)
            if "vz" in y:  # vz' = (1 - drag T) vz + lift - g T + drag wind_z T: the drag as a decay
                decay = 1.0 - p.drag_per_s * T
                inc["vertical"] = ("vz", spc / p.spc_max * p.E3 * g * T * Wr / p.E2 - g * T
                                   + p.drag_per_s * wind_mm_s[2] * T, decay)
            if "Wz" in y:
                inc["yaw"] = ("Wz", ((Wr / p.E6) * (spc - p.E7) / (p.k3 * p.spc_max)
                                     + (sph - p.E8) / p.sph_max) * p.E9 * W360 * T, 1.0)
        for name, (level_name, step, decay) in inc.items():
            level = y[level_name]
            for w in _windows(sg.valid, window):
                # the level the model predicts from the window's first sample (simulated, so the
                # noise of the logged level enters once, not at every step)
                forcing = step[w][1:] + (decay - 1.0) * level[w][0]
                pred = np.concatenate([[0.0], np.cumsum(forcing) if decay == 1.0
                                       else _decayed_sum(forcing, decay)])
                meas = level[w] - level[w][0]
                res = meas - pred
                add(name, res - np.nanmean(res), meas - np.nanmean(meas))
        for rate, stick, ratio in (("Wx", spx, p.E4x / p.E5x), ("Wy", spy, p.E4y / p.E5y)):
            if rate in y:
                v = sg.valid
                add("cyclic", y[rate][v] - ratio * stick[v], y[rate][v])
    out = {}
    for name, (res2, sig2, noise2) in sums.items():
        noise2 = min(noise2, res2)
        # an equation the logs hardly excite (its signal not clearly above the noise) is not judged
        out[name] = math.sqrt((res2 - noise2) / (sig2 - noise2)) if sig2 > 4.0 * noise2 else math.nan
    return out


def _mean_se(x: np.ndarray, batches: int = 10) -> tuple[float, float]:
    """Mean and its standard error by batch means (the samples are correlated in time)."""
    x = x[np.isfinite(x)]
    m = float(np.mean(x))
    nb = min(batches, len(x) // 10)
    if nb < 2:
        return m, float(np.std(x) / math.sqrt(max(1, len(x))))
    parts = np.array_split(x, nb)
    means = np.array([p.mean() for p in parts])
    return m, float(np.std(means, ddof=1) / math.sqrt(nb))


def identify(logs: list[FlightLog], base: HelicopterParams, period_s: float, *,
             servo_alpha: float | None = None, window_s: float = 10.0, min_height_m: float = 0.5,
             correction: str = "weighted", fit_e10: bool = False,
             max_rel_se: float = 0.25, wind_mm_s: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Identification:
    """Estimate the parameters from ``logs`` (see the module docstring); ``base`` supplies what the
    logs cannot tell (E1, E5x, E5y, E3, E10, ranges, g) and the servo lag unless ``servo_alpha``;
    ``wind_mm_s`` is the steady wind the logs were flown in (model frame, mm/s).
    An estimate with a relative standard error above ``max_rel_se`` is dropped (base value kept)."""
    from sitl.runtime.participant import UserError

    if correction not in ("weighted", "source", "none"):
        raise ValueError(f"correction must be weighted, source or none, got {correction!r}")
    T = period_s
    lag = None
    if servo_alpha is None:
        lag = estimate_lag(logs, T, min_height_m * 1e3)
        alpha = lag.value
    else:
        alpha = servo_alpha
    if not 0 < alpha <= 1:
        raise UserError(f"servo alpha {alpha}: must be in (0, 1]")
    window = max(3, round(window_s / T))
    segs = [s for log in logs for s in _segments(log, T, alpha, min_height_m * 1e3)]
    if not any(s.valid.any() for s in segs):
        raise UserError(f"no airborne samples (z above {min_height_m:g} m) in the logs")
    p = replace(base, servo_alpha=alpha) if alpha >= SERVO_ALPHA_MIN else base
    est: dict[str, Estimate] = {}
    notes: list[str] = []
    if lag is not None:
        est["servo_alpha"] = lag
    if alpha < SERVO_ALPHA_MIN:
        notes.append(f"the servo lag {alpha:.3g} is below what the simulator flies ({SERVO_ALPHA_MIN:g}): "
                     "the configuration written keeps the base one's")
    per = {}

    # 1) hover: averages
    hover = [s for s in segs if s.experiment == "hover"]
    if hover:
        n = sum(int(s.valid.sum()) for s in hover)
        for name, col in (("E7", "spc"), ("E8", "sph"), ("sth_h", "sth")):
            v = np.concatenate([s.ua[s.valid, _INPUTS[col]] for s in hover])
            est[name] = Estimate(*_mean_se(v), "hover", n)
        if all("Wr" in s.y for s in hover):
            est["E6"] = Estimate(*_mean_se(np.concatenate([s.y["Wr"][s.valid] for s in hover])), "hover", n)
    else:
        notes.append("no hover log: E7 and E8 from the yaw equation, E6 from the lift balance")

    def fit(label, fn, *a):
        try:
            res = fn(*a)
        except _Unidentifiable:
            notes.append(f"{label}: the logs do not excite it enough to separate its unknowns "
                         "(fly the experiment that does)")
            return None
        if res is None:
            notes.append(f"{label}: no usable samples (missing columns or no airborne data)")
        return res

    # 2, 3) rotor
    r = fit("rotor equation (k1, k2)", _rotor, segs, window)
    if r is not None:
        th, cov, n = r
        per["rotor"] = n
        est["k1"] = Estimate(th[0], math.sqrt(cov[0, 0]), "rotor", n)
        E1sq = p.E1 ** 2
        est["k2"] = Estimate(th[1] * E1sq, math.sqrt(cov[1, 1]) * E1sq, "rotor", n)
        est["_rotor_corr"] = Estimate(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]), 0.0, "rotor", n)
    # 4) vertical
    r = fit("vertical equation (E3/E2, drag)", _vertical, segs, window, p, T, wind_mm_s)
    if r is not None:
        th, cov, n = r
        est["E3/E2"] = Estimate(th[0], math.sqrt(cov[0, 0]), "vertical", n)
    # 5) cyclic
    for axis, name in (("x", "E4x/E5x"), ("y", "E4y/E5y")):
        r = fit(f"cyclic {axis} ({name})", _cyclic, segs, axis)
        if r is not None:
            th, cov, n = r
            est[name] = Estimate(th[0], math.sqrt(cov[0, 0]), "cyclic", n)
    # 6, 7) yaw
    if "E7" in est and "E8" in est:
        r = fit("yaw equation (E9, k3)", _yaw, segs, window, p, T, est["E7"].value, est["E8"].value)
        if r is not None:
            th, cov, n = r
            b1, b3 = th
            v11, v33, v13 = cov[0, 0], cov[1, 1], cov[0, 1]
    else:
        r = fit("yaw equation (E7, E8, E9, k3)", _yaw, segs, window, p, T)
        if r is not None:
            th, cov, n = r
            b1, b2, b3, b4 = th
            v11, v33, v13 = cov[0, 0], cov[2, 2], cov[0, 2]
            g_e7 = np.array([b2 / b1**2, -1 / b1, 0, 0])
            g_e8 = np.array([0, 0, b4 / b3**2, -1 / b3])
            est["E7"] = Estimate(-b2 / b1, math.sqrt(g_e7 @ cov @ g_e7), "yaw", n)
            est["E8"] = Estimate(-b4 / b3, math.sqrt(g_e8 @ cov @ g_e8), "yaw", n)
    if r is not None:
        est["E9"] = Estimate(b3 * p.sph_max, math.sqrt(v33) * p.sph_max, "yaw", n)
        # q = E6 k3 = E9 / (b1 max spc) = b3 max sph / (b1 max spc)
        q = b3 * p.sph_max / (b1 * p.spc_max)
        rel_q = math.sqrt(max(0.0, v33 / b3**2 + v11 / b1**2 - 2 * v13 / (b1 * b3)))
        est["_E6k3"] = Estimate(q, abs(q) * rel_q, "yaw", n)
    # 8) lateral
    r = fit("lateral equation (k4, E10, drag)", _lateral, segs, window, p, T, wind_mm_s)
    if r is not None:
        th, cov, n = r
        c0, sl, drag = th
        est["drag_per_s"] = Estimate(drag, math.sqrt(cov[2, 2]), "lateral", n)
        cov = cov[:2, :2]
        k4 = c0 / (sl * p.sph_max)
        gk = np.array([1 / (sl * p.sph_max), -c0 / (sl**2 * p.sph_max)])
        est["k4"] = Estimate(k4, math.sqrt(gk @ cov @ gk), "lateral", n)
        est["E10"] = Estimate(p.gravity / c0, p.gravity / c0**2 * math.sqrt(cov[0, 0]), "lateral", n)
    # an estimate that is not a valid value, or is mostly noise, is not an identification
    for name in [k for k in est if k != "_rotor_corr"]:
        e = est[name]
        label = {"_E6k3": "E6 k3 (for k3)", "sth_h": "the hover throttle"}.get(name, name)
        if not (math.isfinite(e.value) and math.isfinite(e.se)) or e.value <= 0:
            notes.append(f"{label}: the fit gives {e.value:.4g}, not a valid value: the logs do not "
                         "determine it (kept from the base configuration)")
            del est[name]
        elif e.rel_se > max_rel_se:
            notes.append(f"{label}: {e.value:.4g} +- {100 * e.rel_se:.0f} %: too uncertain to use "
                         f"(more than {100 * max_rel_se:g} %); kept from the base configuration")
            del est[name]
    # E6 without hover: lift balance
    if "E6" not in est and "E7" in est and "E3/E2" in est:
        e7, r32 = est["E7"], est["E3/E2"]
        E6 = p.spc_max / (e7.value * r32.value)
        est["E6"] = Estimate(E6, E6 * math.hypot(e7.rel_se, r32.rel_se), "lift balance", 0)
        notes.append("E6 from the lift balance E6 = max(spc) / (E7 E3/E2): the lift hover check is "
                     "then satisfied by construction")
    if "_E6k3" in est and "E6" in est:
        q, e6 = est["_E6k3"], est["E6"]
        k3 = q.value / e6.value
        est["k3"] = Estimate(k3, abs(k3) * math.hypot(q.rel_se, e6.rel_se), "yaw", q.samples)

    missing = [k for k in IDENTIFIED if k not in est]
    if missing:
        notes.append("not identified (kept from the base configuration): " + ", ".join(missing))
    corrected, hover_raw, hover_z = _correct(est, p, correction)
    try:
        params = _params(p, corrected, fit_e10 and "E10" in est, est)
    except ValueError as exc:
        raise UserError(f"the identified values make no valid model ({exc}); check the logs "
                        "and the base configuration") from None
    try:
        raw_params = _params(p, {**corrected, **{k: est[k].value for k in corrected if k in est}},
                             fit_e10 and "E10" in est, est)
    except ValueError:
        raw_params = None
    residuals = residual_check(logs, params, T, window_s, min_height_m, wind_mm_s)
    raw_residuals = residual_check(logs, raw_params, T, window_s, min_height_m, wind_mm_s) if raw_params else {}
    return Identification(estimates=est, corrected=corrected, hover_raw=hover_raw, hover_z=hover_z,
                          params=params, notes=notes, logs=[lg.source for lg in logs], correction=correction,
                          servo_alpha=alpha, residuals=residuals, raw_residuals=raw_residuals)


def _value(est, p, name):
    if name in est:
        return est[name].value
    if name == "E3/E2":
        return p.E3 / p.E2
    if name == "sth_h":
        return p.hover_inputs[4]
    return getattr(p, name)


def _correct(est, p: HelicopterParams, mode: str):
    """Corrected values of E6, E7, E8, k1, k2, E3/E2, k4 (and k3) satisfying the hover equations."""
    names = ["E6", "E7", "E8", "k1", "k2", "E3/E2", "k4", "sth_h"]
    m = np.log([_value(est, p, n) for n in names])
    rel = np.array([est[n].rel_se if n in est else 0.0 for n in names])
    known = np.array([n in est for n in names])
    # log-linear hover equations A m = b
    A = np.zeros((3, len(names)))
    b = np.zeros(3)
    ix = {n: i for i, n in enumerate(names)}
    A[0, [ix["E7"], ix["E3/E2"], ix["E6"]]] = 1.0           # lift: E7 (E3/E2) E6 = max spc
    b[0] = math.log(p.spc_max)
    A[1, [ix["k4"], ix["E8"]]] = [1.0, -1.0]                 # tail: k4 max sph = E8
    b[1] = -math.log(p.sph_max)
    A[2, [ix["sth_h"], ix["k2"], ix["k1"], ix["E6"], ix["E7"]]] = [1.0, -1.0, 1.0, -2.0, -1.0]
    b[2] = -2.0 * math.log(p.E1)                             # throttle: sth^h = k2/k1 (E6/E1)^2 E7
    names_eq = ("lift", "tail", "throttle")
    miss = A @ m - b
    rows = [0, 1] + ([2] if "sth_h" in est else [])
    # the hover residuals of the raw set, and how many standard errors they are
    # a value the logs did not give is the base configuration's guess: let the correction move it
    var = np.where(known, np.maximum(rel, 1e-12) ** 2, 1.0)
    hover_raw, hover_z = {}, {}
    for k in rows:
        hover_raw[names_eq[k]] = float(math.expm1(miss[k]))
        s = math.sqrt(float(A[k] ** 2 @ var))
        hover_z[names_eq[k]] = float(miss[k] / s) if s > 0 else 0.0
    corrected = {n: float(_value(est, p, n)) for n in names}
    if mode == "none":
        pass
    elif mode == "source":
        corrected["E3/E2"] = p.spc_max / (corrected["E7"] * corrected["E6"])
        corrected["k4"] = corrected["E8"] / p.sph_max
    else:
        Ar, br = A[rows], b[rows]
        W = np.diag(var)
        S = Ar @ W @ Ar.T
        m_c = m - W @ Ar.T @ np.linalg.solve(S, Ar @ m - br)
        corrected = {n: float(math.exp(v)) for n, v in zip(names, m_c)}
    # the yaw equation measured E6 k3: keep that product
    q = est["_E6k3"].value if "_E6k3" in est else p.E6 * p.k3
    corrected["k3"] = q / corrected["E6"]
    return corrected, hover_raw, hover_z


def _params(p: HelicopterParams, c: dict, fit_e10: bool, est) -> HelicopterParams:
    upd = {
        "E6": c["E6"], "E7": c["E7"], "E8": c["E8"], "k1": c["k1"], "k2": c["k2"], "k3": c["k3"],
        "k4": c["k4"], "E2": p.E3 / c["E3/E2"],
    }
    if "E4x/E5x" in est:
        upd["E4x"] = est["E4x/E5x"].value * p.E5x
    if "E4y/E5y" in est:
        upd["E4y"] = est["E4y/E5y"].value * p.E5y
    if "E9" in est:
        upd["E9"] = est["E9"].value
    if fit_e10:
        upd["E10"] = est["E10"].value
    if "drag_per_s" in est:
        upd["drag_per_s"] = est["drag_per_s"].value
    return replace(p, **{k: float(v) for k, v in upd.items()})


def final_value(ident: Identification, name: str) -> float:
    """The value of ``name`` (a parameter or a ratio of IDENTIFIED) in the proposed set."""
    if "/" in name:
        a, b = name.split("/")
        return getattr(ident.params, a) / getattr(ident.params, b)
    if name == "sth_h":
        return ident.params.hover_inputs[4]
    return getattr(ident.params, name)


def model_toml(ident: Identification) -> str:
    """The ``[model]`` section of the identified parameters, with the estimates as comments."""
    lines = ["# Model parameters identified by `sitl-tools identify` (hero-sitl) from:"]
    lines += [f"#   {src}" for src in ident.logs]
    lines.append(f"# servo lag alpha {ident.servo_alpha:g}; hover correction: {ident.correction}")
    lines.append("# estimate +- standard error (source), then the value written below:")
    for name in (*IDENTIFIED, "drag_per_s", "E10"):
        e = ident.estimates.get(name)
        final = final_value(ident, name)
        if e is None:
            lines.append(f"#   {name:<8} not identified -> {final:.6g}")
        else:
            lines.append(f"#   {name:<8} {e.value:.6g} +- {e.se:.2g} ({e.source}) -> {final:.6g}")
    for w in ident.warnings():
        lines.append(f"# WARNING: {w}")
    lines.append("[model]")
    for f in fields(HelicopterParams):
        v = getattr(ident.params, f.name)
        lines.append(f"{f.name} = {v if isinstance(v, int) else repr(float(v))}")
    return "\n".join(lines) + "\n"


# -- command line -----------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = __doc__
    parser.add_argument("logs", nargs="+", metavar="LOG",
                        help="flight logs (.csv as written by experiment or read by import-log, or .rrd); "
                             "NAME=PATH names the experiment a log is (default: its '# experiment:' "
                             "line, else its file name), 'hover' marking the hover log")
    parser.add_argument("--config", metavar="FILE.toml",
                        help="base configuration: what the logs cannot tell (E1, E5x, E5y, E3, E10, input "
                             "ranges, g), the servo lag and the period (default: built-in)")
    parser.add_argument("--period", type=int, metavar="MS", help="control period in ms (default 50)")
    parser.add_argument("--servo-alpha", type=positive, metavar="A",
                        help="servo lag of the logged vehicle (default: estimated from the logs' roll and "
                             "pitch rates; the tool fails when they cannot tell it)")
    parser.add_argument("--window", type=positive, default=10.0, metavar="S",
                        help="length of the integration windows (default 10 s)")
    parser.add_argument("--min-height", type=float, default=0.5, metavar="M",
                        help="ignore samples at or below this height (on or near the ground; default 0.5 m)")
    parser.add_argument("--correction", choices=("weighted", "source", "none"), default="weighted",
                        help="how the hover equations correct the set (default weighted)")
    parser.add_argument("--fit-e10", action="store_true", help="also write the E10 estimate (default: keep the base E10)")
    parser.add_argument("--wind", type=float, nargs=2, metavar=("SPEED", "FROM"),
                        help="the steady wind the logs were flown in: m/s, degrees it blows from (default calm)")
    parser.add_argument("--out", metavar="FILE.toml",
                        help="write the corrected set as a [model] configuration (not when the tool finds "
                             "it inconsistent with the logs: then it exits 1, unless --force)")
    parser.add_argument("--force", action="store_true",
                        help="write the corrected set even when a hover equation or the residual check "
                             "flags it inconsistent (exit 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def _parse_logs(items):
    from sitl.runtime.participant import UserError
    from tools.experiment import EXPERIMENTS

    out = []
    for item in items:
        name, sep, path = item.partition("=")
        if sep and name in EXPERIMENTS:
            if not path:
                raise UserError(f"{item}: no flight log after '=' (NAME=PATH)")
            out.append(read_flight_log(path, name))
        else:
            out.append(read_flight_log(item))
    return out


def run(args: argparse.Namespace) -> int:
    from sitl.runtime.config import load_config
    from sitl.runtime.participant import UserError
    from tools._common import output_path, write_whole

    config = load_config(args.config)
    if args.period is not None:
        config = config.override("dsp", period_ms=args.period)
    if args.servo_alpha is not None and args.servo_alpha > 1:
        raise UserError(f"--servo-alpha {args.servo_alpha}: must be in (0, 1]")
    out = output_path(args.out, "--out") if args.out else None
    logs = _parse_logs(args.logs)
    wind = (0.0, 0.0, 0.0)
    if args.wind is not None:
        from model.wind import WindParams, mean_wind_mm_s

        try:
            wind = mean_wind_mm_s(WindParams(speed_m_s=args.wind[0], from_deg=args.wind[1]))
        except ValueError as exc:
            raise UserError(f"--wind: {exc}") from None
    ident = identify(logs, config.model, config.period_s, servo_alpha=args.servo_alpha,
                     window_s=args.window, min_height_m=args.min_height, correction=args.correction,
                     fit_e10=args.fit_e10, wind_mm_s=wind)
    inconsistent = ident.inconsistencies()
    write = out is not None and (not inconsistent or args.force)
    if write:
        write_whole(out, model_toml(ident))
    status = 1 if inconsistent and not args.force else 0
    if args.json:
        print(json.dumps({
            "estimates": {k: {"value": e.value, "se": e.se, "source": e.source, "samples": e.samples}
                          for k, e in ident.estimates.items() if not k.startswith("_")},
            "servo_alpha": ident.servo_alpha,
            "corrected": ident.corrected, "hover_residuals": ident.hover_raw, "hover_z": ident.hover_z,
            "residuals": ident.residuals, "raw_residuals": ident.raw_residuals,
            "params": {f.name: getattr(ident.params, f.name) for f in fields(HelicopterParams)},
            "notes": ident.notes, "warnings": ident.warnings(), "inconsistent": inconsistent,
            "out": str(out) if write else None}))
        return status
    lag = ident.estimates.get("servo_alpha")
    lag_text = (f"servo lag alpha {lag.value:.4g} +- {lag.se:.2g} (estimated)" if lag is not None
                else f"servo lag alpha {ident.servo_alpha:g} (given)")
    print(f"identify: {len(logs)} log(s), {lag_text}, period {config.period_s * 1e3:g} ms")
    print(f"  {'parameter':<9} {'estimate':>12} {'std error':>10} {'rel':>7}  {'source':<13} {'proposed':>12}")
    for name in (*IDENTIFIED, "drag_per_s", "E10", "sth_h"):
        e = ident.estimates.get(name)
        final = final_value(ident, name)
        label = "sth^h" if name == "sth_h" else name
        if e is None:
            print(f"  {label:<9} {'-':>12} {'':>10} {'':>7}  {'(base)':<13} {final:12.6g}")
        else:
            print(f"  {label:<9} {e.value:12.6g} {e.se:10.2g} {100 * e.rel_se:6.2f}%  {e.source:<13} {final:12.6g}")
    print("  hover equations of the estimates: " + ", ".join(
        f"{k} {100 * v:+.3f}% ({ident.hover_z[k]:+.1f} sigma)" for k, v in ident.hover_raw.items()))
    res = ident.params.hover_residuals()
    print(f"  hover equations of the proposed set ({ident.correction}): lift {res['lift']:+.1e}, "
          f"tail {res['tail']:+.1e}")
    print("  unexplained signal (residual rms / signal rms), raw fit -> proposed set: " + ", ".join(
        f"{k} {100 * ident.raw_residuals.get(k, math.nan):.2f}% -> {100 * v:.2f}%"
        for k, v in ident.residuals.items()))
    for note in ident.notes:
        print(f"  note: {note}")
    for w in ident.warnings():
        print(f"  WARNING: {w}")
    if write:
        print(f"  wrote {out} (run it: sitl --config {out})")
    elif out is not None:
        print(f"identify: {out} NOT written: the proposed set is inconsistent with the logs (above); "
              "the raw fit is printed; --force writes it anyway", file=sys.stderr)
    return status
