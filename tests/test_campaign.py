"""``sitl-tools campaign``: spec checks, results, summary, plots, run k alone, resume, killed workers,
--rerun-worst; the local backend with real processes."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from campaign_support import TOOLS, campaign, children, cmdline, write_spec
from sitl.runtime.config import to_toml
from tools.campaign.results import wilson_interval, worst_runs
from tools.campaign.spec import load_spec
from tools.fly import FlightResult

COMPARED = ("max_tracking_error_m", "mean_tracking_error_m", "duration_s", "flight_time_s", "saturated_fraction")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One finished campaign (local backend, two workers): its folder."""
    folder = tmp_path_factory.mktemp("campaign")
    spec = write_spec(folder)
    out = campaign(spec, "--out", folder / "out", "--workers", "2")
    assert out.returncode == 0, out.stderr
    return folder


def test_results_hold_every_fly_metric_and_the_draws(reference):
    table = pq.read_table(reference / "out" / "runs.parquet")
    assert table.num_rows == 24 and table.column("run").to_pylist() == list(range(24))
    names = set(table.column_names)
    assert {f.name for f in __import__("dataclasses").fields(FlightResult)} - names == {
        "wall_s", "realtime_factor", "input_total_variation", "input_reversals_per_s"}  # those two: per input
    assert {"completed", "crashed", "failed", "min_separation_m", "seed", "error", "model.k1", "model.k1.scale",
            "wind.speed_m_s", "dsp.period_ms", "input_total_variation.spx", "input_reversals_per_s.sth"} <= names
    rows = table.to_pylist()
    for r in rows:
        assert 0.9 <= r["model.E3.scale"] <= 1.1 and r["model.E3"] == pytest.approx(1.5 * r["model.E3.scale"])
        assert r["dsp.period_ms"] in (40.0, 50.0) and 0 <= r["wind.speed_m_s"] <= 45
        assert r["failed"] == (not r["completed"] or r["crashed"]) and r["error"] == ""
    assert len({r["seed"] for r in rows}) == 24
    assert any(r["failed"] for r in rows) and any(not r["failed"] for r in rows)  # the wind spans the edge


def test_summary_has_percentiles_and_a_wilson_interval(reference):
    s = json.loads((reference / "out" / "summary.json").read_text())
    table = pq.read_table(reference / "out" / "runs.parquet")
    failed = int(np.sum(table.column("failed").to_numpy()))
    assert s["failed"] == failed and s["failure_rate"] == pytest.approx(failed / 24)
    lo, hi = s["failure_rate_95ci"]
    assert lo < failed / 24 < hi and (lo, hi) == pytest.approx(wilson_interval(failed, 24))
    err = table.column("max_tracking_error_m").to_numpy()
    m = s["metrics"]["max_tracking_error_m"]
    assert m["p50"] == pytest.approx(np.percentile(err[np.isfinite(err)], 50))
    assert m["p5"] <= m["p50"] <= m["p95"] <= m["max"]
    assert s["worst_runs"] == worst_runs(table, 10)
    assert "failure rate" in (reference / "out" / "summary.txt").read_text()


def test_wilson_interval_is_right_at_the_edges():
    assert wilson_interval(0, 100)[0] == pytest.approx(0.0, abs=1e-12) and 0.03 < wilson_interval(0, 100)[1] < 0.04
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)


def test_plots_are_images_a_person_can_read(reference):
    from PIL import Image

    for name in ("tracking_cdf.png", "failure_map.png"):
        with Image.open(reference / "out" / "plots" / name) as im:
            assert im.format == "PNG" and im.size[0] >= 600 and im.size[1] >= 400
            colours = np.asarray(im.convert("RGB")).reshape(-1, 3)
            assert len(np.unique(colours, axis=0)) > 20  # something was drawn


def test_run_k_flown_alone_gives_the_same_numbers(reference, tmp_path):
    spec_path = reference / "spec.toml"
    rows = pq.read_table(reference / "out" / "runs.parquet").to_pylist()
    k = worst_runs(pq.read_table(reference / "out" / "runs.parquet"), 1)[0]
    alone = _alone(spec_path, k)
    for c in COMPARED:
        assert alone[c] == pytest.approx(rows[k][c], abs=1e-6, nan_ok=True)
    assert alone["completed"] == rows[k]["completed"] and alone["seed"] == rows[k]["seed"]
    # and with the plain ``sitl-tools fly`` on the configuration the spec draws for run k
    spec = load_spec(spec_path)
    (tmp_path / "run.toml").write_text(to_toml(spec.draw(k).config))
    fly = subprocess.run([*TOOLS, "fly", "--config", str(tmp_path / "run.toml"), "--pattern", "figure8",
                          "--speed", "1", "--size", "8", "--json"], capture_output=True, text=True, timeout=120)
    result = json.loads(fly.stdout)
    for c in COMPARED:
        assert result[c] == pytest.approx(rows[k][c], abs=1e-6, nan_ok=True)


def test_results_do_not_depend_on_the_sharding_or_the_worker_count(reference, tmp_path):
    spec = write_spec(tmp_path, shard_size=24)
    out = campaign(spec, "--out", tmp_path / "one", "--workers", "1", "--no-plots")
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "one" / "runs.parquet").read_bytes() == (reference / "out" / "runs.parquet").read_bytes()


def _wait_for_shards(folder, count, proc, timeout=120):
    deadline = time.monotonic() + timeout
    while len(list((folder / "shards").glob("*.parquet"))) < count:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no shard written in time"
        time.sleep(0.05)


def test_an_interrupted_campaign_resumes_from_its_folder(reference, tmp_path):
    spec = write_spec(tmp_path, shard_size=2)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([*TOOLS, "campaign", str(spec), "--out", str(tmp_path / "out"), "--workers", "1"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                            start_new_session=True)
    try:
        _wait_for_shards(tmp_path / "out", 2, proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the campaign and its workers die at once, mid-shard
        proc.communicate()
    partial = len(list((tmp_path / "out" / "shards").glob("*.parquet")))
    assert 2 <= partial < 12 and not (tmp_path / "out" / "runs.parquet").exists()
    out = campaign(spec, "--out", tmp_path / "out", "--workers", "2", "--no-plots")
    assert out.returncode == 0, out.stderr
    assert f"resuming {tmp_path / 'out'}: {partial} of 12 shards already flown" in out.stderr
    assert (tmp_path / "out" / "runs.parquet").read_bytes() == (reference / "out" / "runs.parquet").read_bytes()


def test_a_killed_local_worker_s_shard_is_retried(reference, tmp_path):
    spec = write_spec(tmp_path, shard_size=2)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([*TOOLS, "campaign", str(spec), "--out", str(tmp_path / "out"), "--workers", "2",
                             "--no-plots"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, text=True)
    _wait_for_shards(tmp_path / "out", 1, proc)
    workers = [c for c in children(proc.pid) if "resource_tracker" not in cmdline(c)]
    assert workers, "no worker process found"
    os.kill(workers[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert "a worker process died; resubmitting" in stderr
    assert (tmp_path / "out" / "runs.parquet").read_bytes() == (reference / "out" / "runs.parquet").read_bytes()


def _alive(pid: int) -> bool:
    try:
        state = [line for line in open(f"/proc/{pid}/status") if line.startswith("State:")][0]
    except (OSError, IndexError):
        return False
    return "zombie" not in state


def test_the_workers_of_a_killed_campaign_exit_with_it(tmp_path):
    spec = write_spec(tmp_path, runs=60, shard_size=2)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([*TOOLS, "campaign", str(spec), "--out", str(tmp_path / "out"), "--workers", "2",
                             "--no-plots"], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)
    workers = []
    try:
        _wait_for_shards(tmp_path / "out", 1, proc)
        workers = children(proc.pid)
        assert len(workers) >= 2, [cmdline(c) for c in workers]
        proc.kill()  # the campaign alone (the OOM killer, kill -9): not its process group
        proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while any(_alive(w) for w in workers):
            assert time.monotonic() < deadline, [cmdline(w) for w in workers if _alive(w)]
            time.sleep(0.05)
    finally:
        for w in workers:  # whatever the outcome, no process of this test is left behind
            if _alive(w):
                os.kill(w, signal.SIGKILL)


def test_rerun_worst_records_the_worst_runs_with_the_same_numbers(reference, tmp_path):
    from sitl.runtime.recording import read_recording

    import shutil

    shutil.copytree(reference / "out", tmp_path / "out")
    out = campaign(reference / "spec.toml", "--out", tmp_path / "out", "--rerun-worst", "2", "--no-plots")
    assert out.returncode == 0, out.stderr
    worst = worst_runs(pq.read_table(reference / "out" / "runs.parquet"), 2)
    lines = [line for line in out.stdout.splitlines() if line.startswith("run ")]
    assert len(lines) == 2 and all("same numbers" in line for line in lines)
    for k in worst:
        rec = read_recording(tmp_path / "out" / "worst" / f"run-{k:06d}.rrd")
        t, x = rec.series("x")
        assert len(t) > 100


@pytest.mark.parametrize("text, message", [
    ("[campaign]\nruns = 0\n", "runs = 0: must be 1..10000000"),
    ("[campaign]\nruns = 3\n[[parameters]]\nkey = \"model.nope\"\nlow = 0.0\nhigh = 1.0\n",
     "'model.nope' is not a configuration key"),
    ("[campaign]\nruns = 3\n[[parameters]]\nkey = \"sim.model\"\ndist = \"constant\"\nvalue = 1.0\n",
     "sim.model is not a number"),
    ("[campaign]\nruns = 3\n[[parameters]]\nkey = \"model.k1\"\ndist = \"gamma\"\n", "dist = 'gamma'"),
    ("[campaign]\nruns = 3\n[plots]\nfailure_map = [\"seed\", \"model.k1\"]\n", "model.k1 is not drawn"),
    ("[campaign]\nruns = 3\n[mission]\npattern = \"circle\"\n", "pattern = 'circle'"),
    ("[campaign]\nruns = 3\n[wind]\n", "unknown key(s) wind"),
    ("[campaign]\nruns = 3\n[[parameters]]\nkey = \"model.servo_alpha\"\ndist = \"constant\"\nvalue = 7.0\n",
     "none of the first 3 runs draws a valid configuration"),
    ("mission = 3\n[campaign]\nruns = 3\n", "mission must be a table"),
    ("campaign = 3\n", "campaign must be a table"),
    ("parameters = [5]\n[campaign]\nruns = 3\n", "[[parameters]] #1 must be a table"),
    ("failures = [5]\n[campaign]\nruns = 3\n", "[[failures]] #1 must be a table"),
    ("[campaign]\nruns = 3\n[config]\nfile = 3\n", "[config] file = 3 must name a configuration file"),
    ("[campaign]\nruns = 3\n[config]\nset = 5\n", "[config] set must be a table"),
    ("[campaign]\nruns = 3\n[config.set]\n\"wind.speed\" = 5\n", "'wind.speed' is not a configuration key"),
    ("[campaign]\nruns = 3\n[[parameters]]\nkey = \"wind.speed_m_s\"\nlow = 0.0\nhigh = 1.0\n"
     "[[parameters]]\nkeys = [\"model.k1\", \"wind.speed_m_s\"]\nlow = 0.0\nhigh = 1.0\n",
     "wind.speed_m_s is drawn twice"),
    ("[campaign]\nruns = 3\n[[parameters]]\nkey = \"sim.seed\"\nlow = 0.0\nhigh = 1.0\n",
     "sim.seed is drawn for each run"),
])
def test_spec_errors_are_one_line_and_exit_2(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    out = campaign(tmp_path / "bad.toml", "--out", tmp_path / "out")
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl-tools campaign:") and message in lines[0], out.stderr


def test_a_campaign_needs_its_output_folder(tmp_path):
    out = campaign(write_spec(tmp_path, runs=2))
    assert out.returncode == 2 and out.stderr.strip() == ("sitl-tools campaign: --out DIR is required "
                                                          "(the campaign's output folder)")


def test_an_output_folder_belongs_to_one_campaign(reference, tmp_path):
    other = write_spec(tmp_path, runs=5)
    out = campaign(other, "--out", reference / "out")
    assert out.returncode == 2 and "holds another campaign" in out.stderr


WPL = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t37.4106000\t-6.0023000\t0.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t4.0\t1
2\t0\t3\t16\t0\t0\t0\t0\t{a[0]:.7f}\t{a[1]:.7f}\t4.0\t1
3\t0\t3\t178\t1\t2.0\t-1\t0\t0\t0\t0\t1
4\t0\t3\t16\t0\t1.0\t0\t90\t{b[0]:.7f}\t{b[1]:.7f}\t5.0\t1
5\t0\t0\t16\t0\t0\t0\tnan\t{c[0]:.7f}\t{c[1]:.7f}\t4.0\t1
"""


def _wpl(folder):
    from model.units import Home
    from sitl.runtime.config import DEFAULT_HOME

    home = Home(*DEFAULT_HOME)
    geo = [home.to_geographic(n * 1e3, -e * 1e3) for n, e in ((8, 0), (8, 8), (0, 0))]
    path = folder / "square.waypoints"
    path.write_text(WPL.format(a=geo[0], b=geo[1], c=geo[2]))
    return path, home


def test_a_qgc_wpl_mission_file_is_read_as_the_mavlink_front_end_reads_items(tmp_path):
    from tools.waypoint_file import load_waypoint_file

    path, home = _wpl(tmp_path)
    a, b, c = load_waypoint_file(path, home)
    # 1e-7 deg in the file is about 11 mm
    assert (a.x_mm, a.y_mm, a.z_mm, a.speed_mm_s) == (pytest.approx(8000, abs=6), pytest.approx(0, abs=6), 4000, None)
    assert b.speed_mm_s == 2000.0 and b.acceptance_mm == 1000.0 and b.z_mm == 5000.0
    assert b.heading_steps == pytest.approx(-1024.0)  # 90 deg clockwise (East) is -90 deg in the model frame
    assert c.heading_steps is None and c.z_mm == pytest.approx(4000.0) and c.speed_mm_s == 2000.0


@pytest.mark.parametrize("text, message", [
    ("QGC WPL 100\n", "not a QGC WPL 110 file"),
    ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t37.4\t-6.0\n", ":2: expected 12 columns"),
    ("QGC WPL 110\n1\t0\t3\t183\t0\t0\t0\t0\t0\t0\t0\t1\n", ":2: command 183 is not flown here"),
    ("QGC WPL 110\n1\t0\t1\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", ":2: frame 1 is not a global frame"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t37.4\t-6.0\t0\t1\n", "no NAV_WAYPOINT item to fly"),
])
def test_mission_file_errors_name_the_line(tmp_path, text, message):
    (tmp_path / "m.waypoints").write_text(text)
    (tmp_path / "spec.toml").write_text('[campaign]\nruns = 2\n[mission]\nfile = "m.waypoints"\n')
    out = campaign(tmp_path / "spec.toml", "--out", tmp_path / "out")
    assert out.returncode == 2 and message in out.stderr, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_a_campaign_flies_a_mission_file(tmp_path):
    _wpl(tmp_path)
    rows = _flown(tmp_path, '[campaign]\nruns = 4\nseed = 3\nshard_size = 2\n[mission]\nfile = "square.waypoints"\n'
                            'speed_m_s = 1.0\n[[parameters]]\nkeys = ["model.E3", "model.E9"]\napply = "scale"\n'
                            'low = 0.95\nhigh = 1.05\n')
    assert all(r["pattern"] == "file:square.waypoints" and r["waypoints"] == 3 for r in rows)
    assert all(r["completed"] for r in rows)
    k = 2
    assert _alone(tmp_path / "spec.toml", k)["max_tracking_error_m"] == pytest.approx(
        rows[k]["max_tracking_error_m"], abs=1e-6)


def _flown(tmp_path, spec_text: str) -> list[dict]:
    """The rows of the campaign ``spec_text`` flown into ``tmp_path/out`` (its spec ``tmp_path/spec.toml``)."""
    (tmp_path / "spec.toml").write_text(spec_text)
    out = campaign(tmp_path / "spec.toml", "--out", tmp_path / "out", "--no-plots")
    assert out.returncode == 0, out.stderr
    return pq.read_table(tmp_path / "out" / "runs.parquet").to_pylist()


def _alone(spec_path, k: int) -> dict:
    """``campaign SPEC --run k``: run k flown alone, its JSON."""
    out = subprocess.run([*TOOLS, "campaign", str(spec_path), "--run", str(k)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_a_parameter_error_campaign_flies_the_drawn_plant_on_the_nominal_design(tmp_path):
    """plant.* draws change the flown helicopter only: every run's law is the nominal design, its
    plant the drawn one; run k alone flies the same numbers."""
    rows = _flown(tmp_path, '[campaign]\nruns = 4\nseed = 11\nshard_size = 2\n[mission]\npattern = "figure8"\n'
                            '[[parameters]]\nkeys = ["plant.E3", "plant.E7", "plant.k1"]\nlow = 0.9\nhigh = 1.1\n')
    assert all(r["completed"] and 0.9 <= r["plant.E3"] <= 1.1 for r in rows)
    assert len({r["max_tracking_error_m"] for r in rows}) == 4  # each its own helicopter
    spec = load_spec(tmp_path / "spec.toml")
    from sitl.runtime.simulation import build_vehicle
    from model.units import Home

    nominal = build_vehicle(spec.base, home=Home(0.0, 0.0, 0.0)).airframe
    for k in (1, 3):
        af = build_vehicle(spec.draw(k).config, home=Home(0.0, 0.0, 0.0)).airframe
        assert af.params == nominal.params and af.plant.params.E3 == nominal.params.E3 * rows[k]["plant.E3"]
        assert af.controller.kappa.gain(0.0).tolist() == nominal.controller.kappa.gain(0.0).tolist()
        assert _alone(tmp_path / "spec.toml", k)["max_tracking_error_m"] == pytest.approx(
            rows[k]["max_tracking_error_m"], abs=1e-6)


def test_on_a_terminal_a_progress_bar_shows_the_runs_and_an_eta(tmp_path):
    import pty

    spec = write_spec(tmp_path, runs=6, shard_size=2)
    master, slave = pty.openpty()
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([*TOOLS, "campaign", str(spec), "--out", str(tmp_path / "out"), "--workers", "1",
                             "--no-plots"], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave, env=env)
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not chunk:
            break
        seen += chunk
    proc.wait(120)
    os.close(master)
    assert proc.returncode == 0
    text = seen.decode()
    assert "campaign [" in text and "6/6 runs" in text and "ETA" in text and "elapsed" in text
    assert "2/6 runs" in text  # drawn as shards finish, not only at the end


def test_runs_whose_draw_is_refused_are_rows_and_the_campaign_goes_on(tmp_path):
    (tmp_path / "spec.toml").write_text(
        '[campaign]\nruns = 12\nseed = 1\nshard_size = 4\n[mission]\npattern = "line"\nsize_m = 4.0\n'
        '[[parameters]]\nkey = "model.servo_alpha"\ndist = "choice"\nvalues = [0.5, 7.0]\n')
    out = campaign(tmp_path / "spec.toml", "--out", tmp_path / "out", "--workers", "2", "--no-plots")
    assert out.returncode == 0, out.stderr
    rows = pq.read_table(tmp_path / "out" / "runs.parquet").to_pylist()
    refused = [r for r in rows if r["error"]]
    flown = [r for r in rows if not r["error"]]
    assert refused and flown
    assert all(r["failed"] and not r["completed"] and "servo_alpha" in r["error"] for r in refused)
    assert all(r["error"].startswith(f"run {r['run']}'s draw: [model] servo_alpha") for r in refused), refused[0]
    assert all(r["model.servo_alpha"] == 7.0 for r in refused)  # what was drawn, to see what was refused
    assert all(r["model.servo_alpha"] == 0.5 and r["completed"] for r in flown)
    assert f"({len(refused)} drawn configurations refused)" in out.stdout
    # the worst runs are runs that flew: a refused draw has nothing to re-fly or record
    assert set(json.loads((tmp_path / "out" / "summary.json").read_text())["worst_runs"]) <= {r["run"] for r in flown}
    out = campaign(tmp_path / "spec.toml", "--out", tmp_path / "out", "--rerun-worst", "2", "--no-plots")
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stdout.splitlines() if line.startswith("run ")]
    assert len(lines) == 2 and all("same numbers" in line and "completed" in line for line in lines), lines
    assert len(list((tmp_path / "out" / "worst").glob("run-*.rrd"))) == 2


FAILURE_SPEC = """\
[campaign]
runs = 6
seed = 3
shard_size = 3

[mission]
pattern = "figure8"
speed_m_s = 1.0
size_m = 8.0
scenario = "gust.toml"

[[failures]]
do = "fail engine"
at_s = [20.0, 30.0]
probability = 0.5
"""


def test_drawn_failures_and_a_scenario_fly_in_every_run_and_run_k_alone_gives_its_row(tmp_path):
    from tools.campaign.runs import run_one, run_shard
    from tools.campaign.spec import load_spec

    (tmp_path / "gust.toml").write_text('[[event]]\ntime_s = 12.0\ndo = "wind 4 90 light"\n', encoding="utf-8")
    (tmp_path / "spec.toml").write_text(FAILURE_SPEC, encoding="utf-8")
    spec = load_spec(tmp_path / "spec.toml")
    assert "failure.0.at_s" in spec.parameter_columns()
    rows = run_shard(spec, 0, list(range(6))).rows
    failed = [r for r in rows if not math.isnan(r["failure.0.at_s"])]
    flown = [r for r in rows if math.isnan(r["failure.0.at_s"])]
    assert failed and flown  # probability 0.5 over 6 runs, this seed: both kinds
    assert all(20.0 <= r["failure.0.at_s"] <= 30.0 and r["failed"] and not r["completed"]
               and r["duration_s"] < 50.0 for r in failed)  # engine out: it lands, the run ends 10 s later
    assert all(r["completed"] and not r["failed"] for r in flown)
    for k in (0, 1):
        alone, _ = run_one(spec, k)
        assert {c: v for c, v in alone.items() if not (isinstance(v, float) and math.isnan(v))} == \
            {c: v for c, v in rows[k].items() if not (isinstance(v, float) and math.isnan(v))}


@pytest.mark.parametrize("table, message", [
    ('do = "fail warp drive"\nat_s = 3.0', "do = 'fail warp drive'"),
    ('do = "fail engine"\nat_s = [30.0, 10.0]', "low <= high"),
    ('do = "fail engine"\nat_s = "soon"', "at_s must be"),
    ('do = "fail engine"\nat_s = 3.0\nprobability = 1.5', "probability must be"),
    ('do = "fail engine"\nat_s = 3.0\nwhen = 1', "unknown key"),
])
def test_a_bad_failure_table_is_refused_with_its_reason(tmp_path, table, message):
    from sitl.runtime.participant import UserError
    from tools.campaign.spec import load_spec

    spec = FAILURE_SPEC.replace('scenario = "gust.toml"\n', "").split("[[failures]]")[0]
    (tmp_path / "spec.toml").write_text(spec + "[[failures]]\n" + table + "\n", encoding="utf-8")
    with pytest.raises(UserError, match=re.escape(message) if "'" in message else message):
        load_spec(tmp_path / "spec.toml")
