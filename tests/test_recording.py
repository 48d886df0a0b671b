"""Recording and viewing: real .rrd files written by the recorder, read back with RrdReader,
verified by Rerun's own ``rerun rrd verify``; a real ``sitl --record`` stopped by signals;
``sitl-tools plot`` and ``import-log``. No test opens a viewer window (nothing spawns one)
and the XDG folders are temporary (conftest), so Rerun's config and analytics are untouched."""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from model.params import INPUT_NAMES, OUTPUT_NAMES
from model.units import W360
from sitl.runtime.config import load_config
from sitl.runtime.participant import UserError
from sitl.runtime.recording import Recorder, layout as L, read_recording
from sitl.runtime.recording.reader import RecordingError
from sitl.runtime.participant import Participant
from sitl.core.vehicle import Waypoint

pytestmark = pytest.mark.timeout(120)

RAD = 2 * math.pi / W360


def _rerun_cli() -> list[str]:
    exe = shutil.which("rerun")
    if exe:
        return [exe]
    return [sys.executable, "-m", "rerun"]


def _verify(path, *extra) -> subprocess.CompletedProcess:
    return subprocess.run([*_rerun_cli(), "rrd", "verify", *extra, str(path)], capture_output=True, text=True,
                          timeout=60, stdin=subprocess.DEVNULL)


class _Transport(Participant):
    """Stands in for a transport: logs a command, an ack and an error through ``sim.recorder``."""

    name = "fake transport"

    def __init__(self):
        self.found = None

    def start(self, sim):
        self.found = sim.recorder  # the recorder's role starts it first: it is there already

    def before_step(self, sim):
        if sim.vehicle.steps == 3 and self.found is not None:
            self.found.log_event("PV_WRITE16 port 10121 = 1 (take off)", "INFO", source="dsp")
            self.found.log_event("ack PV_WRITE16 10121", "DEBUG", source="dsp")
            self.found.log_error(7, 0, source="dsp", context="CartesianWaypoint")
        if sim.vehicle.steps == 5:
            sim.vehicle.inject_error(12, 3)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A short lockstep square flight recorded to an .rrd file (shared by several tests)."""
    from tools.fly import fly_pattern

    base = tmp_path_factory.mktemp("flight")
    with pytest.MonkeyPatch.context() as mp:
        for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
            (base / name).mkdir()
            mp.setenv(name, str(base / name))
        path = base / "square.rrd"
        recorder = Recorder(path, lockstep_batch=128)  # several batches even in a short flight
        transport = _Transport()
        result = fly_pattern(load_config(None), pattern="square", speed_m_s=2.0, size_m=4.0,
                             participants=[transport, recorder])
    assert result.completed
    vehicle = recorder.vehicle
    return {"path": path, "result": result, "recorder": recorder, "transport": transport,
            "outputs": vehicle.airframe.outputs(), "inputs": vehicle.airframe.inputs(),
            "steps": vehicle.steps, "base": base}


def test_flight_reads_back_with_one_row_per_control_period(flight):
    from rerun.chunk import RrdReader

    path, steps = flight["path"], flight["steps"]
    assert flight["recorder"].error is None
    assert flight["recorder"].batches > 1
    summary = RrdReader(path).store().summary()  # the footer is there: store() needs it
    for entity in L.SERIES_GROUPS:  # one entity per quantity (layout.SERIES: where each variable is)
        assert f"{entity} " in summary
    rec = read_recording(path)
    expected_steps = np.arange(steps + 1)  # row 0 is the initial state
    for name in INPUT_NAMES + OUTPUT_NAMES:
        t, v = rec.series(name)
        assert v.shape == (steps + 1,), name
        np.testing.assert_array_equal(rec.steps(L.SERIES[name][0]), expected_steps)
        np.testing.assert_allclose(t, expected_steps * 0.05, atol=1e-12)
        assert np.all(np.isfinite(v)), name
    t, pos, quat = rec.poses()
    assert len(t) == steps + 1
    np.testing.assert_array_equal(rec.steps(L.TRACKING_ERROR), expected_steps[::L.ERROR_EVERY_STEPS])
    x_t = rec.series("x")[0]
    for path_ in L.HELD_PATHS:  # sent on change only: every step's value held from the last row
        t_held = rec.scalars(path_)[0]
        assert t_held[0] == 0.0 and t_held[-1] == x_t[-1], path_
        assert np.all(np.isfinite(rec.held(path_, x_t))), path_


def test_last_rows_are_the_final_state_in_physical_units(flight):
    rec = read_recording(flight["path"])
    out, inp = flight["outputs"], flight["inputs"]
    scale = [1e-3] * 6 + [RAD] * 6 + [1.0]
    for k, name in enumerate(OUTPUT_NAMES):
        assert rec.series(name)[1][-1] == pytest.approx(out[k] * scale[k], rel=1e-12, abs=1e-12), name
    for k, name in enumerate(INPUT_NAMES):
        assert rec.series(name)[1][-1] == inp[k], name
    _, pos, quat = rec.poses()
    np.testing.assert_allclose(pos[-1], np.array(out[0:3]) / 1e3, rtol=1e-6, atol=1e-6)
    q = L.quaternions(out[6] * RAD, out[7] * RAD, out[8] * RAD)
    assert abs(float(np.dot(quat[-1], q))) == pytest.approx(1.0, abs=1e-6)  # same rotation (q ~ -q)
    assert rec.series("z")[1][-1] == pytest.approx(3.0, abs=0.2)  # flew at the take-off height


def test_rotation_convention_matches_the_model():
    # positive pitch By: nose down (the model accelerates forwards); positive roll Bx: thrust towards -y
    def rotate(q, v):
        x, y, z, w = q
        u = np.array([x, y, z])
        return v + 2 * np.cross(u, np.cross(u, v) + w * v)

    q = L.quaternions(0.0, 0.3, 0.0)
    assert rotate(q, np.array([1.0, 0, 0]))[2] < 0
    assert rotate(q, np.array([0, 0, 1.0]))[0] > 0
    q = L.quaternions(0.3, 0.0, 0.0)
    assert rotate(q, np.array([0, 0, 1.0]))[1] < 0
    q = L.quaternions(0.0, 0.0, math.pi / 2)  # yaw 90 deg: counter-clockwise, nose to the West (+y)
    np.testing.assert_allclose(rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)


def test_events_scene_and_transport_events_are_recorded(flight):
    rec = read_recording(flight["path"])
    assert flight["transport"].found is flight["recorder"]
    texts = [(src, level, text) for _, src, level, text in rec.events()]
    vehicle = [text for src, _, text in texts if src == "vehicle"]
    assert any(t.startswith("waypoint #0 accepted: x 4.000 y 0.000 z 3.000 m") for t in vehicle)
    for seq in range(4):
        assert f"waypoint #{seq} reached" in vehicle
    assert "mode landed -> taking_off" in vehicle and "mode taking_off -> flying" in vehicle
    assert ("vehicle", "ERROR", "DSP error 12 (detail 3): DSP fault 12") in texts
    assert ("dsp", "INFO", "PV_WRITE16 port 10121 = 1 (take off)") in texts
    assert ("dsp", "DEBUG", "ack PV_WRITE16 10121") in texts
    assert ("dsp", "ERROR", "CartesianWaypoint: DSP error 7 (detail 0): waypoint buffer full: waypoint refused") \
        in texts
    assert vehicle[-1].startswith("recording finished (pattern completed)")
    wps, labels = rec.waypoints()
    np.testing.assert_allclose(wps, [[4, 0, 3], [4, 4, 3], [0, 4, 3], [0, 0, 3]], atol=1e-6)
    assert labels == ["#0", "#1", "#2", "#3"]
    boxes = rec.temporal[L.TARGET]["Boxes3D:centers"].values
    assert sum(len(b) for b in boxes) == 4 and any(len(b) == 0 for b in boxes)  # shown, then hidden
    trail = rec.trail()  # appended strips, joined: every position exactly once
    _, x = rec.series("x")
    assert len(trail) == len(x)
    np.testing.assert_allclose(trail[:, 0], x, atol=1e-5)
    assert rec.static["/"]["ViewCoordinates:xyz"]  # FLU declared for the 3D view's space
    assert rec.static[f"{L.HELICOPTER}/rotor"]
    flags = rec.scalars(L.STATUS_FLAGS)[1]
    assert flags[-1, 2] == 1.0 and flags[0, 2] == 0.0  # flying at the end, not at the start
    err = rec.scalars(L.TRACKING_ERROR)[1]
    # row 0 is the vehicle on the ground before the pattern's take-off (the recorder starts first)
    assert np.all(np.isnan(err[0])) and np.all(np.isfinite(err[1:])) and err[1:, 0].max() < 2.0


class _Retuner(Participant):
    """Queues four waypoints during the take-off, then retunes the vehicle in flight as a
    ground station's PARAM_SET does (sitl.core.tuning): the buffer capacity down to the four
    queued (flow control 0) and back up, and the horizontal tolerance while a waypoint is
    active. Notes what the vehicle itself says after every step."""

    name = "retuner"

    def __init__(self):
        self.said = []  # (step, may_send, queued, capacity)
        self.tolerance_step = None

    def start(self, sim):
        sim.vehicle.take_off()
        for k in range(4):
            sim.vehicle.push_waypoint(Waypoint(2000.0 * (k + 1), 0.0, 3000.0, 0.0))

    def before_step(self, sim):
        from sitl.core.tuning import set_tuning

        v = sim.vehicle
        if v.steps == 5:
            set_tuning(v, "buffer_capacity", 4)  # four queued: the buffer is full now
        elif v.steps == 20:
            set_tuning(v, "buffer_capacity", 16)
        elif v.active is not None and self.tolerance_step is None:
            set_tuning(v, "tolerance_xy_mm", 1234.0)
            self.tolerance_step = v.steps + 1  # the box changes with the next recorded row

    def after_step(self, sim, events):
        v = sim.vehicle
        self.said.append((v.steps, v.may_send, v.queued, v.capacity))
        if v.steps >= 60 * 20:
            sim.stop("enough")


def test_retuned_buffer_and_tolerance_are_recorded_as_the_vehicle_has_them(tmp_path):
    """Regression (issue 9 item 4): the recorder used to copy the capacity and tolerances at
    start, so after an in-flight retune it recorded flow control 1 with the buffer full."""
    from model.units import Home
    from sitl.runtime.simulation import Simulation, build_vehicle

    vehicle = build_vehicle(load_config(None), home=Home(37.4, -6.0, 0.0))
    path = tmp_path / "retune.rrd"
    retuner = _Retuner()
    Simulation(vehicle, None, [retuner, Recorder(path, lockstep_batch=64)]).run()
    rec = read_recording(path)
    t_all = rec.series("x")[0]  # every step; the status series are held between changes
    steps = rec.steps(L.OUTPUT_POSITION)
    flags = dict(zip(steps.tolist(), rec.held(L.STATUS_FLAGS, t_all)[:, 0]))
    said = {step: (may, queued, cap) for step, may, queued, cap in retuner.said}
    assert any(not may for may, _, _ in said.values()) and any(may for may, _, _ in said.values())
    assert said[6] == (False, 4, 4) and flags[6] == 0.0  # full after the retune to 4
    assert {step: flags[step] for step in said} == {step: float(may) for step, (may, _, _) in said.items()}
    buffer = dict(zip(steps.tolist(), map(tuple, rec.held(L.STATUS_BUFFER, t_all))))
    assert {step: buffer[step] for step in said} == {step: (q, c) for step, (_, q, c) in said.items()}
    boxes = rec.temporal[L.TARGET]["Boxes3D:half_sizes"]
    at = dict(zip(boxes.step.tolist(), boxes.values))
    assert retuner.tolerance_step in at
    np.testing.assert_allclose(at[retuner.tolerance_step][0][:2], [1.234, 1.234], rtol=1e-6)
    before = [b for s, b in at.items() if s < retuner.tolerance_step and len(b)]
    default_xy_m = load_config(None).guidance.tolerance_xy_mm / 1e3
    assert default_xy_m != pytest.approx(1.234)
    assert before and before[-1][0][0] == pytest.approx(default_xy_m)  # the box before the retune


def test_recording_verifies_and_carries_the_blueprint(flight):
    from rerun.chunk import RrdReader

    done = _verify(flight["path"])
    assert done.returncode == 0, done.stderr
    assert [b.kind for b in RrdReader(flight["path"]).blueprints()] == ["blueprint"]


def test_paced_recording_is_on_disk_within_a_second(tmp_path):
    """In real time the file is never more than about a second behind the simulation."""
    from sitl.runtime.clock import make_clock
    from sitl.runtime.simulation import Simulation, build_vehicle
    from model.units import Home

    config = load_config(None)
    vehicle = build_vehicle(config, home=Home(37.4, -6.0, 0.0))
    path = tmp_path / "paced.rrd"
    speedup = 10.0
    sim = Simulation(vehicle, make_clock(config.period_s, speedup), [Recorder(path)], duration_s=120)
    runner = threading.Thread(target=sim.run, daemon=True)
    runner.start()
    try:
        lags = []
        deadline = time.monotonic() + 30
        while len(lags) < 3 and time.monotonic() < deadline:
            now_sim = vehicle.time_s
            if path.exists() and path.stat().st_size > 20000:
                try:
                    t, _ = read_recording(path).series("z")
                except (RecordingError, KeyError):  # not yet the first batch
                    time.sleep(0.1)
                    continue
                if len(t):
                    lags.append((now_sim - t[-1]) / speedup)  # wall seconds behind
            time.sleep(0.3)  # poll interval, not a wait for the result
    finally:
        sim.stop("test done")
        runner.join(30)
    assert len(lags) == 3, "no data reached the file"
    assert max(lags) < 1.6, lags  # flushed every second (plus a read's slack)
    assert _verify(path).returncode == 0


def _start_sitl(path: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sitl", "--transport", "none", "--speedup", "5", "--duration", "60",
         "--record", str(path), *extra],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def _wait_for_rows(path: Path, proc: subprocess.Popen, min_time_s: float, timeout: float = 40.0) -> float:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        if path.exists() and path.stat().st_size > 20000:
            try:
                t, _ = read_recording(path).series("z")
                if len(t) and t[-1] >= min_time_s:
                    return float(t[-1])
            except (RecordingError, KeyError):
                pass
        time.sleep(0.2)
    raise AssertionError(f"{path} never reached {min_time_s} s of data")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_mid_flight_leaves_a_verified_complete_file(tmp_path, signum):
    name = signal.Signals(signum).name
    path = tmp_path / "term.rrd"
    proc = _start_sitl(path)
    try:
        seen = _wait_for_rows(path, proc, 2.0)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    m = re.search(rf"stopped \(signal {name}\): (\d+) steps", err)
    assert m, err
    steps = int(m.group(1))
    done = _verify(path)
    assert done.returncode == 0, done.stderr
    rec = read_recording(path)
    assert not rec.truncated
    t, _ = rec.series("z")
    assert t[-1] >= seen
    assert rec.steps(L.OUTPUT_POSITION)[-1] == steps  # nothing lost: every step up to the stop
    assert t[-1] == pytest.approx(steps * 0.05)
    assert rec.events()[-1][3] == f"recording finished (signal {name})"
    assert np.all(np.isnan(rec.scalars(L.TRACKING_ERROR)[1]))  # on the ground, idle: nothing tracked


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_sitl_tools_fly_with_a_verified_complete_file(tmp_path, signum):
    """The recorder installs no handler: ``sitl-tools`` owns the signals, and the interrupt
    unwinds through the simulation, which closes the recorder (footer written)."""
    name = signal.Signals(signum).name
    path = tmp_path / "fly.rrd"
    proc = subprocess.Popen(  # a pattern far longer than the test: only the signal ends it
        [sys.executable, "-m", "tools.cli", "fly", "--pattern", "square", "--size", "9000", "--speed", "0.05",
         "--record", str(path)], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 60
        while not (path.exists() and path.stat().st_size > 300_000):  # a few batches on disk
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.1)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=40)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signum, err
    assert err.strip().splitlines()[-1] == f"sitl-tools fly: stopped by signal {name}" and "Traceback" not in err
    done = _verify(path)
    assert done.returncode == 0, done.stderr
    rec = read_recording(path)
    assert not rec.truncated and rec.series("z")[0][-1] > 10.0
    assert rec.events()[-1][3] == f"recording finished (signal {name})"


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "kill.rrd"
    proc = _start_sitl(path)
    try:
        _wait_for_rows(path, proc, 2.0)
        # what the simulator has flown when it is killed: read from the file just before
        before = _wait_for_rows(path, proc, 3.0)
        proc.kill()
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rec = read_recording(path)  # no footer, maybe a torn last message: still readable
    t, _ = rec.series("z")
    assert t[-1] >= before
    assert _verify(path, "--check-footers", "false").returncode == 0 or rec.truncated


def _main_sitl(argv):
    from sitl.runtime.cli import main

    return main(argv)


def _main_tools(argv):
    from tools.cli import main

    return main(argv)


@pytest.mark.parametrize("target", ["missing_dir", "is_dir", "under_file", "unwritable"])
def test_bad_output_path_is_exit_2_before_flying(tmp_path, capsys, target):
    (tmp_path / "file.txt").write_text("x")
    path = {"missing_dir": tmp_path / "nope" / "x.rrd", "is_dir": tmp_path,
            "under_file": tmp_path / "file.txt" / "x.rrd", "unwritable": Path("/proc/hero-sitl-test.rrd")}[target]
    assert _main_sitl(["--record", str(path), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "Traceback" not in err
    assert _main_tools(["fly", "--pattern", "line", "--record", str(path)]) == 2
    assert "sitl-tools fly:" in capsys.readouterr().err


def test_bad_viewer_address_is_exit_2(capsys):
    assert _main_sitl(["--rerun-connect", "no-port-here", "--duration", "1"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err


def test_corrupt_or_missing_rrd_is_exit_2(tmp_path, capsys, flight):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(os.urandom(4096))
    assert _main_tools(["plot", str(bad)]) == 2
    assert "not a readable Rerun recording" in capsys.readouterr().err
    assert _main_tools(["plot", str(tmp_path / "none.rrd")]) == 2
    assert "no such file" in capsys.readouterr().err
    text = tmp_path / "text.rrd"
    text.write_text("t,x,y,z\n")
    assert _main_tools(["plot", str(text)]) == 2
    assert _main_tools(["plot", str(flight["path"]), "--decimate", "1.5", "--out", str(tmp_path / "o")]) == 2
    assert "--decimate" in capsys.readouterr().err


def test_plot_writes_every_figure_and_an_animation(flight, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "figs"
    gif = tmp_path / "flight.gif"
    assert _main_tools(["plot", str(flight["path"]), "--out", str(out), "--animate", str(gif),
                        "--frames", "40", "--decimate", "0.3", "--seed", "7"]) == 0
    names = {p.stem for p in out.glob("*.png")}
    assert {"inputs", "positions", "velocities", "attitudes", "rates", "rotor", "tracking", "status",
            "ground_track"} <= names
    for png in out.glob("*.png"):
        with Image.open(png) as im:
            im.verify()
        with Image.open(png) as im:
            assert im.format == "PNG" and im.size[0] >= 600
        assert png.stat().st_size > 10_000, png
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 40
    assert gif.stat().st_size > 20_000
    printed = capsys.readouterr().out.split()
    assert str(gif) in printed


def test_decimation_is_uniform_seeded_and_keeps_the_ends():
    from tools.plot import decimation_mask

    a = decimation_mask(20000, 0.75, seed=1)
    assert a[0] and a[-1]
    assert a.mean() == pytest.approx(0.25, abs=0.02)
    np.testing.assert_array_equal(a, decimation_mask(20000, 0.75, seed=1))
    assert not np.array_equal(a, decimation_mask(20000, 0.75, seed=2))
    assert decimation_mask(100, 0.0, seed=0).all()
    with pytest.raises(UserError):
        decimation_mask(10, 1.0, seed=0)


def _write_log(path: Path, names, data, sep=",", comment="") -> None:
    lines = [comment + sep.join(names)] + [sep.join(repr(float(v)) for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n")


def test_import_log_round_trip_gives_the_same_numbers(tmp_path, capsys):
    rng = np.random.default_rng(5)
    n = 300
    t = np.arange(n) * 0.02 + 1.5
    names = ["t"] + list(OUTPUT_NAMES) + list(INPUT_NAMES) + ["battery"]
    data = np.column_stack([t] + [rng.normal(size=n).cumsum() for _ in names[1:]])
    csv = tmp_path / "status.csv"
    _write_log(csv, names, data, comment="% ")
    out = tmp_path / "status.rrd"
    assert _main_tools(["import-log", str(csv), "--out", str(out)]) == 0
    assert "300 rows" in capsys.readouterr().out
    assert _verify(out).returncode == 0
    rec = read_recording(out)
    for k, name in enumerate(names[1:], start=1):
        tt, v = rec.series(name) if name in L.SERIES else rec.scalars(f"/log/{name}")
        np.testing.assert_allclose(tt, t, atol=1e-9)
        np.testing.assert_array_equal(v, data[:, k])
    _, pos, quat = rec.poses()
    np.testing.assert_allclose(pos, data[:, 1:4], rtol=1e-6, atol=1e-4)
    assert len(rec.trail()) == n
    # the same figures as a simulated flight
    assert _main_tools(["plot", str(out), "--out", str(tmp_path / "figs")]) == 0
    assert (tmp_path / "figs" / "positions.png").exists() and (tmp_path / "figs" / "other_1.png").exists()


def test_import_log_accepts_blank_separated_logs(tmp_path):
    from tools.import_log import import_log

    csv = tmp_path / "log.txt"
    _write_log(csv, ["t", "x", "y", "z", "Wr"], [[0, 0, 0, 0, 1100], [0.05, 0.1, 0.2, 0.3, 1110]], sep=" ")
    n, names = import_log(csv, tmp_path / "log.rrd")
    assert n == 2 and names == ["t", "x", "y", "z", "Wr"]
    assert read_recording(tmp_path / "log.rrd").series("Wr")[1].tolist() == [1100.0, 1110.0]


def test_a_partial_quantity_is_nan_filled_and_left_out_of_a_flight_log(tmp_path):
    from tools.flightlog import read_flight_log
    from tools.import_log import import_log

    csv = tmp_path / "log.csv"  # vx without vy and vz: /outputs/velocity's other two series are NaN
    _write_log(csv, ["t", "x", "y", "z", "vx"], [[0, 0, 0, 0, 0.5], [0.05, 0.1, 0.2, 0.3, 0.6]])
    import_log(csv, tmp_path / "log.rrd")
    rec = read_recording(tmp_path / "log.rrd")
    assert rec.series("vx")[1].tolist() == [0.5, 0.6] and np.isnan(rec.series("vy")[1]).all()
    assert rec.has_series("vy") and not rec.has_series("Wr") and not rec.has_series("spc")
    log = read_flight_log(tmp_path / "log.rrd")
    assert "vx" in log.columns and "vy" not in log.columns and "vz" not in log.columns


def test_the_reader_reads_the_layout_before_this_one(tmp_path):
    """Files of the previous layout kept each variable in an entity of its own (/outputs/x, /inputs/spc)."""
    import rerun as rr

    path = tmp_path / "old.rrd"
    rec = rr.RecordingStream(L.APPLICATION_ID, recording_id="old-layout")
    rec.save(str(path))
    times = [rr.TimeColumn(L.TIMELINE, duration=[0.0, 0.05, 0.1])]
    rec.send_columns("/outputs/x", indexes=times, columns=rr.Scalars.columns(scalars=[1.0, 2.0, 3.0]))
    rec.send_columns("/inputs/spc", indexes=times, columns=rr.Scalars.columns(scalars=[700.0, 710.0, 720.0]))
    rec.flush()
    rec.disconnect()
    old = read_recording(path)
    assert old.series("x")[1].tolist() == [1.0, 2.0, 3.0] and old.series("spc")[1].tolist() == [700.0, 710.0, 720.0]
    assert old.has_series("x") and not old.has_series("y")
    with pytest.raises(KeyError):
        old.series("y")
    with pytest.raises(KeyError, match="not one of"):
        old.series("altitude")


def test_every_variable_has_one_place_in_the_layout():
    assert tuple(n for names in L.OUTPUT_GROUPS.values() for n in names) == OUTPUT_NAMES
    assert L.SERIES_GROUPS[L.INPUTS] == INPUT_NAMES and len(L.SERIES) == 18
    assert {L.SERIES[n] for n in L.SERIES} == {(p, k) for p, names in L.SERIES_GROUPS.items()
                                                for k in range(len(names))}


@pytest.mark.parametrize("content, message", [
    ("t,x,q\n0,1,2\n", "missing required column(s) y, z"),
    ("x,y,z\n1,2,3\n", "missing required column(s) t"),
    ("t,x,y,z\n0,1,2\n", "line 2: 3 values for 4 columns"),
    ("t,x,y,z\n0,1,2,abc\n", "line 2: 'abc' is not a number"),
    ("t,x,y,z\n1,0,0,0\n0,0,0,0\n", "column t goes backwards at line 3"),
    ("t,x,y,z\n", "a header but no data rows"),
    ("", "empty"),
    ("t,x,x,y,z\n0,0,0,0,0\n", "appear more than once"),
])
def test_import_log_bad_csv_is_exit_2(tmp_path, capsys, content, message):
    csv = tmp_path / "bad.csv"
    csv.write_text(content)
    assert _main_tools(["import-log", str(csv), "--out", str(tmp_path / "bad.rrd")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "bad.rrd").exists()


def test_import_log_missing_file_and_bad_output(tmp_path, capsys):
    assert _main_tools(["import-log", str(tmp_path / "none.csv")]) == 2
    assert "no such file" in capsys.readouterr().err
    csv = tmp_path / "ok.csv"
    csv.write_text("t,x,y,z\n0,0,0,0\n")
    assert _main_tools(["import-log", str(csv), "--out", str(tmp_path / "no" / "x.rrd")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_two_recordings_in_one_process_do_not_collide(tmp_path):
    from tools.fly import fly_pattern

    a, b = Recorder(tmp_path / "a.rrd"), Recorder(tmp_path / "b.rrd")
    config = load_config(None)
    fly_pattern(config, pattern="line", speed_m_s=2.0, size_m=2.0, participants=[a])
    fly_pattern(config.override("sim", seed=3), pattern="line", speed_m_s=2.0, size_m=2.0, participants=[b])
    ra, rb = read_recording(a.path), read_recording(b.path)
    assert ra.recording_id != rb.recording_id
    assert len(ra.series("x")[0]) == a.vehicle.steps + 1
    assert len(rb.series("x")[0]) == b.vehicle.steps + 1


def test_plot_of_a_cut_recording_says_so(flight, tmp_path, capsys):
    """A file cut mid-message (as kill -9 leaves it) is plotted as far as it goes, and plot says so."""
    data = flight["path"].read_bytes()
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert _main_tools(["plot", str(cut), "--out", str(tmp_path / "figs")]) == 0
    err = capsys.readouterr().err
    assert f"sitl-tools plot: {cut} ends abruptly" in err and "plotted up to t =" in err
    assert (tmp_path / "figs" / "positions.png").exists()


def test_envelope_thins_a_long_series_and_keeps_every_peak():
    from tools.plot import envelope

    rng = np.random.default_rng(3)
    v = rng.normal(size=(200_000, 2))
    v[123_457, 0], v[7, 1] = 50.0, -40.0
    idx = envelope(len(v), v, max_points=2000)
    assert len(idx) <= 2002 and idx[0] == 0 and idx[-1] == len(v) - 1 and np.all(np.diff(idx) > 0)
    assert 123_457 in idx and 7 in idx
    np.testing.assert_array_equal(envelope(100, v[:100]), np.arange(100))


def test_status_plot_has_one_row_per_flag_and_named_references(flight, tmp_path):
    import matplotlib

    matplotlib.use("Agg", force=True)
    from tools import plot as P

    assert P._REFERENCE_OVERLAY["y"][2] == "y^h" and P._REFERENCE_OVERLAY["Bz"][2] == "Bz^h"
    assert [label for _, label in P.FIGURES["inputs"][1]] == [
        "spc (collective)", "spx (cyclic x)", "spy (cyclic y)", "sph (tail rotor)", "sth (throttle)"]
    written = P.plot_recording(flight["path"], tmp_path / "figs")
    from PIL import Image

    with Image.open(tmp_path / "figs" / "status.png") as im:  # six rows: taller than wide-ish panels
        assert im.size[1] >= 700
    assert any(p.stem == "status" for p in written)


def test_every_event_kind_is_logged_as_readable_text():
    from sitl.core import events as ev
    from sitl.core.separation import Collision, NearMiss
    from sitl.core.vehicle import Waypoint
    from sitl.runtime.recording.recorder import describe_event

    assert describe_event(ev.SpeedClamped(0, 12000.0, 8000.0)) == (
        "speed 12 m/s above the envelope: flying 8 m/s", "WARN")
    assert describe_event(NearMiss(0, 2, 3.5)) == ("near miss: robot 2 at 3.50 m", "WARN")
    assert describe_event(Collision(0, 2, 1.2, 4.0))[1] == "ERROR"
    kinds = [c for c in vars(ev).values() if isinstance(c, type) and issubclass(c, ev.Event) and c is not ev.Event]
    for kind in kinds:  # none falls back to its repr
        fields = {f: 0 for f in kind.__dataclass_fields__ if f != "time_ms"}
        for name in ("old", "new", "name", "cause", "text", "turbulence"):
            if name in fields:
                fields[name] = "x"
        if "waypoint" in fields:
            fields["waypoint"] = Waypoint(0.0, 0.0, 0.0)
        text, _ = describe_event(kind(0, **fields))
        assert not text.startswith(kind.__name__ + "("), kind


class _HoldWatcher(Participant):
    """Takes off, flies one waypoint with a hold; notes the step at which the hold lets it go."""

    def __init__(self) -> None:
        self.released = None
        self._had = False

    def start(self, sim):
        sim.vehicle.take_off()
        sim.vehicle.push_waypoint(Waypoint(1000.0, 0.0, 3000.0, 0.0, hold_s=1.0))

    def after_step(self, sim, events):
        v = sim.vehicle
        self._had = self._had or v.active is not None
        if self._had and v.active is None and self.released is None:
            self.released = v.steps
        if self.released is not None and v.steps >= self.released + 20:
            sim.stop("done")


def test_the_target_box_goes_when_a_hold_ends_without_an_event(tmp_path):
    """A hold's end clears the active waypoint with no event of its own, so the recorder must see
    the vehicle every step of the per-step loop (skipping it between events would leave the box)."""
    from model.units import Home
    from sitl.runtime.simulation import Simulation, build_vehicle

    vehicle = build_vehicle(load_config(None), home=Home(37.4, -6.0, 0.0))
    watcher, path = _HoldWatcher(), tmp_path / "hold.rrd"
    Simulation(vehicle, None, [watcher, Recorder(path)]).run()
    assert watcher.released is not None
    boxes = read_recording(path).temporal[L.TARGET]["Boxes3D:half_sizes"]
    cleared = [step for step, b in zip(boxes.step.tolist(), boxes.values) if not len(b)]
    assert watcher.released in cleared
