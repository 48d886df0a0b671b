"""``sitl-tools campaign``: spec checks, results, summary, plots, run k alone, resume, killed workers,
--rerun-worst; the local backend with real processes."""

from __future__ import annotations

import json
import os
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
    assert {f.name for f in __import__("dataclasses").fields(FlightResult)} - names == {"wall_s", "realtime_factor"}
    assert {"completed", "crashed", "failed", "min_separation_m", "seed", "error", "model.k1", "model.k1.scale",
            "disturbance.gust_mm_s2", "dsp.period_ms"} <= names
    rows = table.to_pylist()
    for r in rows:
        assert 0.9 <= r["model.E3.scale"] <= 1.1 and r["model.E3"] == pytest.approx(1.5 * r["model.E3.scale"])
        assert r["dsp.period_ms"] in (40.0, 50.0) and 0 <= r["disturbance.gust_mm_s2"] <= 9000
        assert r["failed"] == (not r["completed"] or r["crashed"]) and r["error"] == ""
    assert len({r["seed"] for r in rows}) == 24
    assert any(r["failed"] for r in rows) and any(not r["failed"] for r in rows)  # the gusts span the edge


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
    out = subprocess.run([*TOOLS, "campaign", str(spec_path), "--out", str(tmp_path / "x"), "--run", str(k)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    alone = json.loads(out.stdout)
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
     "run 0's draw is not a valid configuration"),
])
def test_spec_errors_are_one_line_and_exit_2(tmp_path, text, message):
    (tmp_path / "bad.toml").write_text(text)
    out = campaign(tmp_path / "bad.toml", "--out", tmp_path / "out")
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sitl-tools campaign:") and message in lines[0], out.stderr


def test_an_output_folder_belongs_to_one_campaign(reference, tmp_path):
    other = write_spec(tmp_path, runs=5)
    out = campaign(other, "--out", reference / "out")
    assert out.returncode == 2 and "holds another campaign" in out.stderr
