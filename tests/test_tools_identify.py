"""Identification experiments (section 4.4.2) and ``identify``: recovery of a perturbed vehicle.

The "true" vehicle has k1, k2, k3, E3, E4x, E4y, E6, E7, E8 and E9 each off the
design values by up to +-20 %, with E2 and k4 then set by the hover equations
(a helicopter that hovers); E1, E5x, E5y and E10 are the design's (the
identification takes them as known, as the source does). The pilot knows
only the design model.
"""

import json
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from model.params import ControlParams, HelicopterParams
from tools.experiment import EXPERIMENTS, NOISE_PRESETS, fly_all, fly_experiment, parse_noise
from tools.flightlog import read_flight_log, write_csv
from tools.identify import IDENTIFIED, final_value, identify

T = 0.05
DESIGN = HelicopterParams()
CONTROL = ControlParams()


def perturbed(seed: int) -> HelicopterParams:
    """A vehicle off the design by up to +-20 % per parameter that can hover: its hover
    throttle k2/k1 (E6/E1)^2 E7 must leave some of the range (a draw that needs more than
    90 % throttle to hover is redrawn -- no pilot could fly it)."""
    rng = np.random.default_rng(seed)
    names = ("k1", "k2", "k3", "E3", "E4x", "E4y", "E6", "E7", "E8", "E9")
    while True:
        p = replace(DESIGN, **{n: getattr(DESIGN, n) * (1 + rng.uniform(-0.2, 0.2)) for n in names})
        p = replace(p, E2=p.E7 * p.E3 * p.E6 / p.spc_max, k4=p.E8 / p.sph_max)
        if 0.1 * p.sth_max < p.hover_inputs[4] < 0.9 * p.sth_max:
            return p


def truth(p: HelicopterParams, name: str) -> float:
    if "/" in name:
        a, b = name.split("/")
        return getattr(p, a) / getattr(p, b)
    return getattr(p, name)


def errors(ident, vehicle):
    raw = {n: ident.estimates[n].value / truth(vehicle, n) - 1 for n in IDENTIFIED}
    final = {n: final_value(ident, n) / truth(vehicle, n) - 1 for n in IDENTIFIED}
    return raw, final


@pytest.mark.parametrize("seed", [11, 12])
def test_noise_free_logs_recover_every_parameter_within_0_1_percent(seed):
    vehicle = perturbed(seed)
    logs = list(fly_all(vehicle, DESIGN, T, CONTROL).values())
    ident = identify(logs, DESIGN, T)
    raw, final = errors(ident, vehicle)
    assert max(abs(v) for v in raw.values()) < 1e-3, raw
    assert max(abs(v) for v in final.values()) < 1e-3, final
    assert not ident.warnings() and ident.params.hover_residuals()["lift"] == pytest.approx(0, abs=1e-12)


@pytest.mark.parametrize("seed", [21, 22])
def test_noisy_logs_recover_every_parameter_within_2_percent(seed):
    vehicle = perturbed(seed)
    logs = list(fly_all(vehicle, DESIGN, T, CONTROL, noise=NOISE_PRESETS["typical"], seed=seed).values())
    ident = identify(logs, DESIGN, T)
    raw, final = errors(ident, vehicle)
    assert max(abs(v) for v in raw.values()) < 0.02, raw
    assert max(abs(v) for v in final.values()) < 0.02, final
    # the standard errors are honest: no estimate is off by more than 4.5 of them
    for name in IDENTIFIED:
        e = ident.estimates[name]
        assert abs(e.value - truth(vehicle, name)) < 4.5 * e.se + 1e-9 * abs(e.value), (name, e)
    # the corrected set hovers exactly
    res = ident.params.hover_residuals()
    assert abs(res["lift"]) < 1e-12 and abs(res["tail"]) < 1e-12


def test_without_a_hover_log_the_yaw_equation_gives_E7_E8_and_the_lift_balance_E6():
    vehicle = perturbed(31)
    logs = [log for name, log in fly_all(vehicle, DESIGN, T, CONTROL).items() if name != "hover"]
    ident = identify(logs, DESIGN, T)
    assert ident.estimates["E7"].source == "yaw" and ident.estimates["E6"].source == "lift balance"
    raw, _ = errors(ident, vehicle)
    assert max(abs(v) for v in raw.values()) < 1e-3, raw
    assert any("no hover log" in n for n in ident.notes)


def test_source_correction_keeps_the_hover_values_and_recomputes_E2_and_k4():
    vehicle = perturbed(41)
    logs = list(fly_all(vehicle, DESIGN, T, CONTROL, noise=NOISE_PRESETS["typical"], seed=3).values())
    ident = identify(logs, DESIGN, T, correction="source")
    p, e = ident.params, ident.estimates
    assert p.E6 == e["E6"].value and p.E7 == e["E7"].value and p.E8 == e["E8"].value
    assert p.E2 == pytest.approx(p.E7 * p.E3 * p.E6 / p.spc_max, rel=1e-12)
    assert p.k4 == pytest.approx(p.E8 / p.sph_max, rel=1e-12)


def test_experiments_are_flown_as_described():
    vehicle = perturbed(51)
    for name, exp in EXPERIMENTS.items():
        log = fly_experiment(name, vehicle, DESIGN, T, CONTROL, duration_s=30.0, warmup_s=40.0)
        c = log.columns
        assert len(log) == 601 and log.meta["experiment"] == name
        assert all(np.all(c[u] == np.round(c[u])) for u in ("spc", "spx", "spy", "sph", "sth")), name
        assert c["z"].min() > 15 and c["z"].max() < 30, name  # near hover at 20 m
        for i, role in enumerate(exp.roles):
            u = c[("spc", "spx", "spy", "sph", "sth")[i]]
            if role == "hold":
                assert np.ptp(u) <= 1, (name, i)  # the trim, rounded with error feedback
            if role == "excite":
                assert np.ptp(u) >= exp.amplitude, (name, i)
    hover = fly_experiment("hover", vehicle, DESIGN, T, CONTROL, duration_s=30.0)
    # the pilot found the vehicle's trim, not the design's
    assert np.mean(hover.columns["spc"]) == pytest.approx(vehicle.E7, rel=1e-4)
    assert np.mean(hover.columns["Wr"]) == pytest.approx(vehicle.E6, rel=1e-4)
    assert np.max(np.abs(hover.columns["Bx"])) < 0.01


def test_noise_is_seeded_and_only_on_outputs():
    a = fly_experiment("cyclic", DESIGN, DESIGN, T, CONTROL, duration_s=5, warmup_s=5, noise={"Wx": 0.01}, seed=1)
    b = fly_experiment("cyclic", DESIGN, DESIGN, T, CONTROL, duration_s=5, warmup_s=5, noise={"Wx": 0.01}, seed=1)
    c = fly_experiment("cyclic", DESIGN, DESIGN, T, CONTROL, duration_s=5, warmup_s=5, seed=1)
    assert np.array_equal(a.columns["Wx"], b.columns["Wx"])
    assert np.std(a.columns["Wx"] - c.columns["Wx"]) == pytest.approx(0.01, rel=0.2)
    assert np.array_equal(a.columns["spx"], c.columns["spx"]) and np.array_equal(a.columns["Wy"], c.columns["Wy"])


def test_parse_noise():
    assert parse_noise("typical")["Wr"] == 2.0
    assert parse_noise("velocity=0.1,vz=0.3") == {"vx": 0.1, "vy": 0.1, "vz": 0.3}
    assert parse_noise("none") == {}
    for bad in ("speed=1", "vx=-1", "vx=abc", "vx"):
        with pytest.raises(ValueError):
            parse_noise(bad)


def test_csv_round_trip_is_exact(tmp_path):
    log = fly_experiment("vertical", perturbed(61), DESIGN, T, CONTROL, duration_s=5, warmup_s=5,
                         noise=NOISE_PRESETS["typical"])
    write_csv(tmp_path / "vertical.csv", log)
    back = read_flight_log(tmp_path / "vertical.csv")
    assert back.name == "vertical" and back.meta["seed"] == "0"
    assert np.array_equal(back.t, log.t)
    assert all(np.array_equal(back.columns[k], v) for k, v in log.columns.items())
    assert read_flight_log(tmp_path / "vertical.csv", name="hover").name == "hover"


def test_a_recorded_closed_loop_flight_identifies_exactly(tmp_path):
    """The recorder's layout (row k: state after step k, inputs during it) is what identify reads."""
    pytest.importorskip("rerun")
    r = tools("fly", "--pattern", "figure8", "--record", str(tmp_path / "f8.rrd"))
    assert r.returncode == 0, r.stderr
    ident = identify([read_flight_log(tmp_path / "f8.rrd")], DESIGN, T)
    for name in IDENTIFIED:
        assert ident.estimates[name].value == pytest.approx(truth(DESIGN, name), rel=1e-6), name
    assert ident.estimates["drag_per_s"].value == pytest.approx(DESIGN.drag_per_s, rel=1e-6)


def test_the_drag_is_identified_from_a_flight_in_a_known_wind(tmp_path):
    """A figure-eight in a steady 4 m/s northerly, the wind given to identify; a wrong wind biases it."""
    pytest.importorskip("rerun")
    config = tmp_path / "windy.toml"
    config.write_text("[wind]\nspeed_m_s = 4.0\nfrom_deg = 0.0\n[model]\ndrag_per_s = 0.15\n")
    r = tools("fly", "--pattern", "figure8", "--config", str(config), "--record", str(tmp_path / "w.rrd"))
    assert r.returncode == 0, r.stderr
    log = read_flight_log(tmp_path / "w.rrd")
    ident = identify([log], DESIGN, T, wind_mm_s=(-4000.0, 0.0, 0.0))  # blowing South
    assert ident.estimates["drag_per_s"].value == pytest.approx(0.15, rel=1e-6)
    assert ident.params.drag_per_s == pytest.approx(0.15, rel=1e-6)
    # told calm air, the fit cannot give the true drag: it is biased or (on the smooth envelope
    # trajectory, whose steady legs leave the wind's drag and the side force confounded) so
    # uncertain that the tool refuses it and keeps the base value
    calm = identify([log], DESIGN, T)
    if "drag_per_s" in calm.estimates:
        assert abs(calm.estimates["drag_per_s"].value - 0.15) > 0.01
    else:
        assert any(n.startswith("drag_per_s") and "too uncertain" in n for n in calm.notes), calm.notes
        assert calm.params.drag_per_s == DESIGN.drag_per_s
    r = tools("identify", str(tmp_path / "w.rrd"), "--wind", "4", "0", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["params"]["drag_per_s"] == pytest.approx(0.15, rel=1e-6)


# -- the console scripts ------------------------------------------------------------------------------

def tools(*args, timeout=120, cwd=None):
    exe = shutil.which("sitl-tools")
    cmd = [exe] if exe else [sys.executable, "-m", "tools.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def test_experiment_all_then_identify_then_fly_the_result(tmp_path):
    vehicle = perturbed(71)
    veh = tmp_path / "vehicle.toml"
    veh.write_text("[model]\n" + "".join(f"{n} = {getattr(vehicle, n)!r}\n" for n in (
        "k1", "k2", "k3", "k4", "E2", "E3", "E4x", "E4y", "E6", "E7", "E8", "E9")))
    r = tools("experiment", "all", "--params", str(veh), "--noise", "typical", "--rrd", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("experiment ") == 8
    csvs = sorted(str(p) for p in tmp_path.glob("*.csv"))
    rrds = sorted(str(p) for p in tmp_path.glob("*.rrd"))
    assert len(csvs) == 8 and len(rrds) == 8
    out = tmp_path / "identified.toml"
    r = tools("identify", *csvs, "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    from_csv = json.loads(r.stdout)
    for name in IDENTIFIED:
        assert from_csv["estimates"][name]["value"] == pytest.approx(truth(vehicle, name), rel=0.02), name
    r = tools("identify", *rrds, "--json")
    assert r.returncode == 0, r.stderr
    from_rrd = json.loads(r.stdout)
    for name in IDENTIFIED:
        assert from_rrd["estimates"][name]["value"] == pytest.approx(from_csv["estimates"][name]["value"],
                                                                     rel=1e-12)
    from sitl.runtime.config import load_config

    model = load_config(out).model
    assert model.E6 == pytest.approx(vehicle.E6, rel=0.02) and model.hover_residuals()["lift"] == pytest.approx(0, abs=1e-12)
    r = tools("fly", "--config", str(out), "--pattern", "line", "--size", "3", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["completed"] is True
    r = tools("identify", f"hover={tmp_path / 'hover.csv'}", str(tmp_path / "cyclic.csv"))
    assert r.returncode == 0 and "E4x/E5x" in r.stdout and "not identified" not in r.stderr


@pytest.mark.parametrize("args, message", [
    (["experiment", "bogus"], "invalid choice"),
    (["experiment", "hover", "--noise", "speed=1"], "not an output"),
    (["experiment", "hover", "--params", "missing.toml"], "cannot read configuration"),
    (["experiment", "hover", "--out", "/nonexistent-dir/h.csv"], "does not exist"),
    (["experiment", "all", "--out", "missing-dir"], "existing folder"),
    (["experiment", "hover", "--duration", "-1"], "must be > 0"),
    (["identify"], "required: LOG"),
    (["identify", "missing.csv"], "no such file"),
    (["identify", "junk.csv"], "not a variable name"),
    (["identify", "short.csv"], "too short"),
    (["identify", "noinputs.csv"], "no input column"),
    (["identify", "fast.csv"], "sampled every 20 ms"),
    (["identify", "junk.rrd"], "not a readable Rerun recording"),
    (["identify", "fast.csv", "--servo-alpha", "2"], "must be in (0, 1]"),
    (["identify", "fast.csv", "--out", "/nonexistent-dir/x.toml"], "does not exist"),
])
def test_bad_arguments_and_files_exit_2(tmp_path, args, message):
    (tmp_path / "junk.csv").write_text("this is not, a log\n1,2\n")
    (tmp_path / "junk.rrd").write_bytes(b"RRF2garbage")
    (tmp_path / "short.csv").write_text("t,spc,spx,spy,sph,sth,x,y,z\n0,720,0,0,360,533,0,0,20\n")
    (tmp_path / "noinputs.csv").write_text("t,x,y,z\n" + "".join(f"{k * 0.05},0,0,20\n" for k in range(10)))
    (tmp_path / "fast.csv").write_text("t,spc,spx,spy,sph,sth,x,y,z\n"
                                       + "".join(f"{k * 0.02},720,0,0,360,533,0,0,20\n" for k in range(10)))
    r = tools(*args, cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert message in r.stderr and "Traceback" not in r.stderr


# -- the servo lag from the logs, the residual check, no inconsistent set written ------------------

LAGGED = replace(perturbed(81), servo_alpha=0.35)


@pytest.fixture(scope="module")
def lagged_logs():
    """The eight experiments flown on a vehicle whose servos lag with alpha 0.35 (the design: 0.5)."""
    return fly_all(LAGGED, DESIGN, T, CONTROL, noise=NOISE_PRESETS["typical"], seed=5)


def test_the_servo_lag_is_estimated_and_every_ratio_recovered_within_1_percent(lagged_logs):
    ident = identify(list(lagged_logs.values()), DESIGN, T)  # not told the lag
    lag = ident.estimates["servo_alpha"]
    assert lag.value == pytest.approx(0.35, abs=max(4 * lag.se, 1e-4)) and lag.se < 0.01
    assert ident.servo_alpha == lag.value and ident.params.servo_alpha == lag.value
    _, final = errors(ident, LAGGED)
    assert max(abs(v) for v in final.values()) < 0.01, final
    assert not ident.inconsistencies()
    # told the design's lag instead, the cyclic ratios come out several per cent low -- and the
    # residual check says the model does not explain the logs
    told = identify(list(lagged_logs.values()), DESIGN, T, servo_alpha=0.5)
    _, wrong = errors(told, LAGGED)
    assert wrong["E4x/E5x"] < -0.04 and wrong["E4y/E5y"] < -0.04
    assert any("does not explain the cyclic equation" in w for w in told.inconsistencies())


def test_logs_that_cannot_tell_the_lag_are_an_error_not_a_default(lagged_logs):
    from sitl.runtime.participant import UserError
    from tools.flightlog import FlightLog

    blind = [FlightLog(t=log.t, columns={k: v for k, v in log.columns.items() if k not in ("Wx", "Wy")},
                       meta=log.meta, source=log.source) for log in lagged_logs.values()]
    with pytest.raises(UserError, match="cannot tell the servo lag.*--servo-alpha"):
        identify(blind, DESIGN, T)
    assert identify(blind, DESIGN, T, servo_alpha=0.35).servo_alpha == 0.35


def test_an_inconsistent_set_is_not_written_unless_forced(tmp_path, lagged_logs):
    paths = []
    for name, log in lagged_logs.items():
        write_csv(tmp_path / f"{name}.csv", log)
        paths.append(str(tmp_path / f"{name}.csv"))
    out = tmp_path / "model.toml"
    r = tools("identify", *paths, "--servo-alpha", "0.5", "--out", str(out))
    assert r.returncode == 1 and not out.exists()
    assert "NOT written" in r.stderr and "does not explain the cyclic equation" in r.stdout
    assert "E4x/E5x" in r.stdout  # the raw fit is reported
    r = tools("identify", *paths, "--servo-alpha", "0.5", "--out", str(out), "--force", "--json")
    assert r.returncode == 0 and out.exists()
    report = json.loads(r.stdout)
    assert report["inconsistent"] and report["residuals"]["cyclic"] > 0.05
    out.unlink()
    r = tools("identify", *paths, "--out", str(out), "--json")  # the lag estimated: consistent
    assert r.returncode == 0 and out.exists(), r.stderr
    report = json.loads(r.stdout)
    assert report["servo_alpha"] == pytest.approx(0.35, abs=0.01) and not report["inconsistent"]
    from sitl.runtime.config import load_config

    assert load_config(out).model.servo_alpha == pytest.approx(0.35, abs=0.01)
