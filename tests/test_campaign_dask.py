"""The Dask distributed backend on a real local cluster of two worker processes: the same bytes as the
local backend, and a worker killed mid-campaign has its tasks rerun."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

distributed = pytest.importorskip("distributed", reason="the cluster extra (pip install 'hero-sitl[cluster]')")

from campaign_support import TOOLS, campaign, write_spec  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as c, Client(c) as client:
        client.wait_for_workers(2, timeout=60)
        yield c, client


@pytest.fixture(scope="module")
def local_result(tmp_path_factory):
    folder = tmp_path_factory.mktemp("local")
    spec = write_spec(folder, runs=30, shard_size=2)
    out = campaign(spec, "--out", folder / "out", "--workers", "2")
    assert out.returncode == 0, out.stderr
    return folder / "out"


def test_two_dask_workers_give_the_local_backend_s_bytes(cluster, local_result, tmp_path):
    c, client = cluster
    spec = write_spec(tmp_path, runs=30, shard_size=7)  # another sharding too
    out = campaign(spec, "--out", tmp_path / "out", "--backend", "dask", "--scheduler", c.scheduler_address)
    assert out.returncode == 0, out.stderr
    for name in ("runs.parquet", "summary.json", "plots/tracking_cdf.png", "plots/failure_map.png"):
        assert (tmp_path / "out" / name).read_bytes() == (local_result / name).read_bytes(), name
    # both workers took part
    processing = client.run(lambda dask_worker: dask_worker.state.executed_count)
    assert len(processing) == 2 and all(n > 0 for n in processing.values())


def test_a_killed_dask_worker_s_tasks_are_rerun(cluster, local_result, tmp_path):
    c, client = cluster
    spec = write_spec(tmp_path, runs=30, shard_size=2)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([*TOOLS, "campaign", str(spec), "--out", str(tmp_path / "out"), "--backend", "dask",
                             "--scheduler", c.scheduler_address], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=env, text=True)
    shards = tmp_path / "out" / "shards"
    deadline = time.monotonic() + 120
    while not (shards.exists() and any(shards.glob("*.parquet"))):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no shard finished in time"
        time.sleep(0.02)
    pids = client.run(os.getpid)
    assert proc.poll() is None  # the campaign is still running: the victim has work in hand
    os.kill(min(pids.values()), signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert len(list(shards.glob("*.parquet"))) == 15
    assert (tmp_path / "out" / "runs.parquet").read_bytes() == (local_result / "runs.parquet").read_bytes()
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker
    assert min(pids.values()) not in client.run(os.getpid).values()
