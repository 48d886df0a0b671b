"""Design tools: linearize, gains (kappa tables), kappa files, C header, validate-linear.

python-control is the reference here (and only here): every gain of the
table is compared with ``control.dlqr`` at its own yaw.
"""

import io
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from model.kappa import (PARITY_PROBES, YAW_COLUMNS, ExactKappa, SymmetryError, build_gain_table,
                         weights)
from model.kappa_file import KappaFile, KappaFileError, load_kappa_file, save_kappa_file
from model.linear import design_ab, design_layout, linearize
from model.lqr import lqr_gain, lqr_gains
from model.params import ControlParams, HelicopterParams
from model.units import W360

HALF = W360 // 2
T = 0.05
P = HelicopterParams()
Q, R, N = weights(ControlParams())  # N: the servo rate's cross weight
LAW = ControlParams().law
NX = Q.shape[0]


def rel_rows(K, ref):
    """Largest difference relative to each row's largest reference gain."""
    scale = np.max(np.abs(ref), axis=-1, keepdims=True)
    return float(np.max(np.abs(K - ref) / scale))


@pytest.fixture(scope="module")
def dlqr_all():
    control = pytest.importorskip("control")
    out = np.empty((HALF + 1, 5, NX))
    for yaw in range(HALF + 1):
        out[yaw] = control.dlqr(*design_ab(P, T, float(yaw), LAW), Q, R, N)[0]
    return out


@pytest.fixture(scope="module")
def table():
    return build_gain_table(P, T, Q, R, N, method="table")


# -- the table against python-control -------------------------------------------------------------

def test_table_matches_dlqr_at_all_2049_yaws(table, dlqr_all):
    assert list(table.yaws) == list(range(HALF + 1))
    err = max(rel_rows(table.values[k], dlqr_all[k]) for k in range(HALF + 1))
    assert err <= 1e-9, err


def test_exact_table_matches_dlqr_at_all_2049_yaws(dlqr_all):
    exact = build_gain_table(P, T, Q, R, N, method="exact")
    err = max(rel_rows(exact.values[k], dlqr_all[k]) for k in range(HALF + 1))
    assert err <= 1e-9, err


def test_negative_yaws_by_symmetry_match_dlqr(table):
    control = pytest.importorskip("control")
    for yaw in range(-HALF + 1, 0, 37):
        assert rel_rows(table.lookup(yaw), control.dlqr(*design_ab(P, T, float(yaw), LAW), Q, R, N)[0]) <= 1e-9


def test_parities_are_the_sources(table):
    # K_i1, K_i2, K_i4, K_i5 (x, y, vx, vy) vary with the yaw, each even or odd (and with
    # integral action the x and y integrals); the rest constant
    varying = ~table.constant
    columns = design_layout(LAW).yaw_columns
    assert set(YAW_COLUMNS) <= set(columns)
    assert sorted(set(np.nonzero(varying)[1])) == list(columns)
    assert varying[:, columns].all() and varying.sum() == 5 * len(columns)
    assert set(np.unique(table.parity[varying])) <= {-1, 1}
    assert (table.parity[table.constant] == 0).all()
    # the closed form says which: column x of K0 T(psi) is K0x cos - K0y sin, odd iff K0x = 0
    K0 = ExactKappa(P, T, Q, R, N=N).K0
    for i in range(5):
        for x, y in design_layout(LAW).rotating:
            heading_y_dominates = abs(K0[i, y]) > abs(K0[i, x])
            assert table.parity[i, x] == (-1 if heading_y_dominates else 1)
            assert table.parity[i, y] == (1 if heading_y_dominates else -1)


def test_batched_riccati_equals_per_yaw_solver():
    yaws = [0.0, 1.0, 511.0, 1024.0, -700.0, 2048.0]
    systems = [design_ab(P, T, y, LAW) for y in yaws]
    K = lqr_gains(np.stack([a for a, _ in systems]), np.stack([b for _, b in systems]), Q, R, N)
    for k, (A, B) in enumerate(systems):
        assert rel_rows(K[k], lqr_gain(A, B, Q, R, N)) <= 1e-11


def test_batched_riccati_refuses_an_unstabilisable_system():
    A, B = design_ab(P, T, 0.0, LAW)
    B = B.copy()
    B[:, 0] = B[:, 4] = 0.0  # no collective, no throttle: z and Wr cannot be steered
    with pytest.raises(np.linalg.LinAlgError):
        lqr_gains(A[None], B[None], Q, R)


def test_exact_and_table_methods_agree_and_per_yaw_solver_path(table):
    exact = build_gain_table(P, T, Q, R, N, method="exact")
    assert np.array_equal(exact.parity, table.parity) and np.array_equal(exact.constant, table.constant)
    assert rel_rows(exact.values, table.values) <= 1e-11
    coarse = build_gain_table(P, T, Q, R, N, step=256, solver=lqr_gain)
    assert list(coarse.yaws) == list(range(0, HALF + 1, 256))
    assert rel_rows(coarse.values, table.values[::256]) <= 1e-11


def test_coarse_table_interpolates_and_ends_at_half_turn(table):
    coarse = build_gain_table(P, T, Q, R, N, step=7)
    assert coarse.yaws[-1] == HALF and coarse.yaws[-2] == 2044
    mid = coarse.lookup(10)  # between 7 and 14
    w = 3 / 7
    assert np.allclose(mid, (1 - w) * table.values[7] + w * table.values[14], rtol=0, atol=1e-12)


def test_asymmetric_weights_still_tabulate_but_cross_terms_are_refused():
    Qxy = Q.copy()
    Qxy[1, 1] *= 4  # mirror-symmetric but not rotation-invariant: every gain varies, still even/odd
    t = build_gain_table(P, T, Qxy, R, step=64)
    varies = ~t.constant
    # every gain from a state the plant's dynamics touch varies; the gains from the servo-lag and
    # integral states of decoupled axes may stay constant
    assert varies[:, :11].all() and set(np.unique(t.parity[varies])) <= {-1, 1}
    with pytest.raises(SymmetryError):
        build_gain_table(P, T, Qxy, R, method="exact")
    Qc = Q.copy()
    Qc[0, 4] = Qc[4, 0] = 0.3 * np.sqrt(Q[0, 0] * Q[4, 4])
    with pytest.raises(SymmetryError, match="neither even nor odd"):
        build_gain_table(P, T, Qc, R, step=64)


def test_progress_reports_reach_the_total():
    calls = []
    build_gain_table(P, T, Q, R, N, step=16, progress=lambda d, n: calls.append((d, n)))
    assert calls and calls[-1][0] == calls[-1][1] and all(a[0] <= b[0] for a, b in zip(calls, calls[1:]))
    assert calls[-1][1] == len(range(0, HALF + 1, 16)) + len(PARITY_PROBES) + sum(
        1 for p in PARITY_PROBES if p % 16)


def test_progress_bar_draws_only_on_a_terminal():
    from tools._common import ProgressBar

    class Tty(io.StringIO):
        def isatty(self):
            return True

    plain, tty = io.StringIO(), Tty()
    for stream in (plain, tty):
        bar = ProgressBar("gains", stream=stream)
        for k in range(0, 11):
            bar(k, 10)
    assert plain.getvalue() == ""
    assert "[" + "#" * 30 + "] 10/10" in tty.getvalue() and tty.getvalue().endswith("\n")


# -- kappa files ----------------------------------------------------------------------------------

def make_file(tmp_path, table, name="k.npz"):
    path = tmp_path / name
    save_kappa_file(path, KappaFile(table=table, params=P, period_s=T, Q=Q, R=R, N=N, method="table", step=1))
    return path


def test_kappa_file_round_trip(tmp_path, table):
    kf = load_kappa_file(make_file(tmp_path, table))
    assert np.array_equal(kf.table.values, table.values) and np.array_equal(kf.table.parity, table.parity)
    assert kf.params == P and kf.period_s == T and kf.method == "table" and kf.step == 1
    assert np.array_equal(kf.Q, Q) and np.array_equal(kf.R, R) and np.array_equal(kf.N, N)
    for yaw in (-2047, -5, 0, 3, 2048, 5000):
        assert np.array_equal(kf.table.lookup(yaw), table.lookup(yaw))


def _rewrite(path, **changes):
    data = dict(np.load(path))
    data.update(changes)
    np.savez(path, **data)


@pytest.mark.parametrize("change, message", [
    (lambda d: {"version": np.array(4)}, "format version 4"),
    (lambda d: {"N": d["N"][:, :4]}, "'N' has shape"),
    (lambda d: {"N": np.zeros_like(d["N"])}, "not the LQR of its own design"),
    (lambda d: {"version": np.array(1)}, "version 1 table holds the 11-state seed law"),
    (lambda d: {"states": np.array("x y")}, "'states' must name"),
    (lambda d: {"w360": np.array(360)}, "steps per turn"),
    (lambda d: {"values": d["values"][:-1]}, "'values' has shape"),
    (lambda d: {"step": np.array(0)}, "table step"),
    (lambda d: {"parity": np.zeros((5, NX), np.int8)}, "parity 0 must mark exactly"),
    (lambda d: {"method": np.array("magic")}, "'method' must be"),
    (lambda d: {"params": np.array('{"E6": -1}')}, "bad design parameters"),
    (lambda d: {"period_s": np.array(float("nan"))}, "finite number"),
    (lambda d: {"values": d["values"] * np.where((np.arange(2049) == 700)[:, None, None]
                                                 & (np.arange(NX) == 1), 1.01, 1.0)},
     r"not the LQR of its own design: at yaw 700 K\[s..,y\]"),
])
def test_corrupt_kappa_files_are_refused(tmp_path, table, change, message):
    path = make_file(tmp_path, table)
    _rewrite(path, **change(dict(np.load(path))))
    with pytest.raises(KappaFileError, match=message):
        load_kappa_file(path)


def test_not_a_table_is_refused(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(KappaFileError, match="not a .npz archive"):
        load_kappa_file(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", a=np.arange(3))
    with pytest.raises(KappaFileError, match="not a hero-sitl gain table"):
        load_kappa_file(tmp_path / "other.npz")
    with pytest.raises(KappaFileError, match="no such file"):
        load_kappa_file(tmp_path / "missing.npz")


# -- the C header ---------------------------------------------------------------------------------

C_PROGRAM = r"""
#include <stdio.h>
#include "Kis.h"
int main(void)
{
    double K[KIS_NU][KIS_NX];
    int x9, i, j;
    for (x9 = -KIS_HALF + 1; x9 <= KIS_HALF; ++x9) {
        kappa(x9, K);
        printf("%d", x9);
        for (i = 0; i < KIS_NU; ++i)
            for (j = 0; j < KIS_NX; ++j)
                printf(" %.17g", K[i][j]);
        printf("\n");
    }
    kappa(KIS_HALF + 1 + 3 * KIS_W360, K); /* any int is normalised */
    printf("%d %.17g\n", -KIS_HALF + 1, K[2][0]);
    return 0;
}
"""


@pytest.mark.parametrize("step", [1, 7])
def test_header_compiles_and_matches_the_python_lookup(tmp_path, step):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed: cannot compile the generated header")
    from tools.header import render_header

    t = build_gain_table(P, T, Q, R, N, step=step)
    kf = KappaFile(table=t, params=P, period_s=T, Q=Q, R=R, N=N, method="table", step=step)
    (tmp_path / "Kis.h").write_text(render_header(kf, "test.npz"), encoding="ascii")
    (tmp_path / "main.c").write_text(C_PROGRAM)
    exe = tmp_path / "kappa_test"
    subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-o", str(exe),
                    str(tmp_path / "main.c")], check=True, cwd=tmp_path, timeout=60)
    lines = subprocess.run([str(exe)], check=True, capture_output=True, text=True, timeout=30).stdout.splitlines()
    rows = np.array([[float(v) for v in line.split()] for line in lines[:-1]])
    assert list(rows[:, 0].astype(int)) == list(range(-HALF + 1, HALF + 1))
    for row in rows:
        K = t.lookup(int(row[0]))
        scale = np.max(np.abs(K), axis=1, keepdims=True)
        assert np.max(np.abs(row[1:].reshape(5, NX) - K) / scale) <= 4 * np.finfo(float).eps
    last = lines[-1].split()
    assert float(last[1]) == pytest.approx(t.lookup(int(last[0]))[2, 0], rel=1e-15)
    if step == 1:  # every yaw tabulated: bit for bit
        assert all(np.array_equal(row[1:].reshape(5, NX), t.lookup(int(row[0]))) for row in rows)


def test_header_is_clean_cplusplus_and_unused_is_warning_free(tmp_path, table):
    from tools.header import render_header

    kf = KappaFile(table=table, params=P, period_s=T, Q=Q, R=R, N=N, method="table", step=1)
    (tmp_path / "Kis.h").write_text(render_header(kf), encoding="ascii")
    (tmp_path / "unused.c").write_text('#include "Kis.h"\nint main(void) { return 0; }\n')
    gcc, gxx = shutil.which("gcc"), shutil.which("g++")
    if gcc is None:
        pytest.skip("gcc is not installed")
    subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", "-o", "/dev/null", "unused.c"],
                   check=True, cwd=tmp_path, timeout=60)
    if gxx is not None:
        subprocess.run([gxx, "-x", "c++", "-std=c++11", "-Wall", "-Wextra", "-Werror", "-c", "-o",
                        "/dev/null", "unused.c"], check=True, cwd=tmp_path, timeout=60)


# -- linearize and validate-linear ----------------------------------------------------------------

def test_linearization_report_has_the_sources_study():
    from sitl.runtime.config import Config
    from tools.linearize import linearization_report

    rep = linearization_report(Config(), 512.0)
    assert rep["ranks"] == {"M": 11, "Ms": 13, "N": 11}
    assert rep["controllable"] and rep["output_controllable"] and rep["observable"]
    assert rep["u_hover"][0] == 720 and rep["u_hover"][3] == 360
    assert rep["u_hover"][4] == pytest.approx(533.157, abs=1e-3)
    assert rep["x_hover"][8] == 512 and rep["x_hover"][10] == 1120
    assert rep["closed_loop_spectral_radius"] < 1
    assert sorted(abs(complex(*e)) for e in rep["eigenvalues"])[0] == pytest.approx(0.980959, abs=1e-6)


def test_validate_linear_passes_for_the_exact_jacobians():
    from tools.validate_linear import validate_linear

    for yaw in (0.0, 700.0, -1500.0):
        res = validate_linear(P, T, yaw)
        assert res.passed, res.summary()
        assert res.max_rel < 1e-3


@pytest.mark.parametrize("which, i, j, factor", [
    ("A", 3, 7, 1.003),   # vx from By off by 0.3 %: below the threshold, caught by the order test
    ("B", 4, 3, 1.5),     # vy from sph off by 50 %
    ("A", 10, 10, 0.99),  # rotor damping
    ("B", 9, 0, -1.0),    # collective torque with the wrong sign
])
def test_validate_linear_catches_a_wrong_linearisation(which, i, j, factor):
    from dataclasses import replace

    from tools.validate_linear import validate_linear

    lin = linearize(P, T, 700.0)
    M = getattr(lin, which).copy()
    M[i, j] *= factor
    res = validate_linear(P, T, lin=replace(lin, **{which: M}))
    assert not res.passed
    assert res.first_order or res.max_rel > res.threshold


# -- the console scripts ----------------------------------------------------------------------------

def tools(*args, timeout=120):
    exe = shutil.which("sitl-tools")
    cmd = [exe] if exe else [sys.executable, "-m", "tools.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout)


DESIGN_COMMANDS = ["linearize", "gains", "header", "validate-linear", "experiment", "identify"]


@pytest.mark.parametrize("command", DESIGN_COMMANDS)
def test_every_design_subcommand_has_help(command):
    r = tools(command, "--help")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: sitl-tools " + command)


def test_gains_writes_a_file_that_header_and_fly_use(tmp_path):
    out = tmp_path / "kis.npz"
    r = tools("gains", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "closed-form check" in r.stdout and "passed" in r.stdout and r.stderr == ""  # no bar off a tty
    kf = load_kappa_file(out)
    assert kf.method == "table" and len(kf.table.yaws) == HALF + 1
    r = tools("header", str(out), "--out", str(tmp_path / "Kis.h"))
    assert r.returncode == 0, r.stderr
    assert "static inline void kappa(int x9, double K[KIS_NU][KIS_NX])" in (tmp_path / "Kis.h").read_text()
    r = tools("fly", "--kappa-file", str(out), "--pattern", "line", "--size", "3", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["kappa"] == "table"


def test_gains_with_asymmetric_weights_says_the_closed_form_does_not_apply(tmp_path):
    cfg = tmp_path / "asym.toml"
    q = list(ControlParams().q)
    q[1] *= 4
    cfg.write_text("[control]\nq = [" + ", ".join(repr(v) for v in q) + "]\n")
    r = tools("gains", "--out", str(tmp_path / "k.npz"), "--config", str(cfg), "--step", "32", "--json")
    assert r.returncode == 0, r.stderr
    check = json.loads(r.stdout)["closed_form_check"]
    assert check["applies"] is False and "rotation-invariant" in check["reason"]


def test_validate_linear_cli_fails_loudly_on_wrong_matrices(tmp_path):
    r = tools("linearize", "--yaw", "700", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    data["B"][4][3] *= 1.2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    r = tools("validate-linear", "--matrices", str(bad))
    assert r.returncode == 1
    assert "THE LINEARISATION IS WRONG" in r.stderr and "FAILED" in r.stdout
    r = tools("validate-linear")
    assert r.returncode == 0 and r.stdout.count("passed") == 2, r.stdout + r.stderr


@pytest.mark.parametrize("args, message", [
    (["gains"], "--out"),
    (["gains", "--out", "x.npz", "--step", "0"], "1..2048"),
    (["gains", "--out", "x.npz", "--method", "magic"], "invalid choice"),
    (["gains", "--out", "/nonexistent-dir/x.npz"], "does not exist"),
    (["gains", "--out", "x.npz", "--config", "/nonexistent.toml"], "cannot read configuration"),
    (["linearize", "--yaw", "nan"], "not a finite number"),
    (["linearize", "--period", "0"], "period"),
    (["header", "missing.npz", "--out", "Kis.h"], "no such file"),
    (["header", "junk.npz", "--out", "Kis.h"], "not a .npz archive"),
    (["validate-linear", "--matrices", "missing.json"], "no such file"),
    (["validate-linear", "--matrices", "junk.npz"], "not JSON"),
    (["validate-linear", "--amplitudes", "1,2"], "5 amplitudes"),
    (["fly", "--kappa-file", "missing.npz"], "no such file"),
    (["fly", "--kappa-file", "junk.npz"], "not a .npz archive"),
])
def test_bad_arguments_and_files_exit_2_with_a_message(tmp_path, monkeypatch, args, message):
    (tmp_path / "junk.npz").write_bytes(b"\x00garbage")
    monkeypatch.chdir(tmp_path)
    r = tools(*args)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert message in r.stderr and "Traceback" not in r.stderr


def test_sitl_refuses_a_bad_kappa_file_with_status_2(tmp_path, table):
    exe = shutil.which("sitl")
    cmd = [exe] if exe else [sys.executable, "-m", "sitl"]
    (tmp_path / "junk.npz").write_bytes(b"junk")
    r = subprocess.run([*cmd, "--kappa-file", str(tmp_path / "junk.npz"), "--speedup", "0", "--duration", "1"],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "not a .npz archive" in r.stderr
    good = make_file(tmp_path, table)
    r = subprocess.run([*cmd, "--kappa-file", str(good), "--period", "20", "--speedup", "0", "--duration", "1"],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "designed for a 50 ms period, running at 20 ms" in r.stderr
    r = subprocess.run([*cmd, "--kappa-file", str(good), "--kappa", "lin"], capture_output=True, text=True,
                       timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and "cannot be combined" in r.stderr


def test_sitl_flies_a_kappa_file_and_warns_on_another_vehicle(tmp_path, table):
    exe = shutil.which("sitl")
    cmd = [exe] if exe else [sys.executable, "-m", "sitl"]
    good = make_file(tmp_path, table)
    r = subprocess.run([*cmd, "--kappa-file", str(good), "--speedup", "0", "--duration", "2"],
                       capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    assert "kappa" not in r.stderr.lower() or "warning" not in r.stderr.lower()
    cfg = tmp_path / "other.toml"
    cfg.write_text("[model]\nE9 = 5.0\n")
    r = subprocess.run([*cmd, "--kappa-file", str(good), "--config", str(cfg), "--speedup", "0",
                        "--duration", "2"], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    assert "designed for other model parameters" in r.stderr and "E9 4.8 (table) vs 5" in r.stderr
