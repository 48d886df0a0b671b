"""SIGINT and SIGTERM reach the main thread of every program at once.

The kernel hands a signal sent to a process to any one of its threads that does not block it;
Python runs the handler in the main thread only when that thread next runs, so a main thread
asleep (``sitl-tools bridge -c 'sleep 60'``) would stop a minute late had a reader thread taken
the signal. Every thread but the main one, ours and the Rerun SDK's, must block both: read here
from each thread's ``SigBlk`` in ``/proc``, in the real programs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fleet_support import free_udp_ports

WAIT_S = 30.0
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _threads(pid: int) -> dict[int, tuple[str, int]]:
    """The process's threads: id -> (name, blocked-signal mask)."""
    threads = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
        except FileNotFoundError:  # the thread ended while listed
            continue
        mask = next(int(line.split()[1], 16) for line in status.splitlines() if line.startswith("SigBlk:"))
        threads[int(tid)] = (name, mask)
    return threads


def _takers(pid: int) -> list[str]:
    """The threads other than the main one that would take SIGINT or SIGTERM."""
    return [f"{name} ({tid})" for tid, (name, mask) in _threads(pid).items()
            if tid != pid and any(not mask & (1 << (s - 1)) for s in STOP_SIGNALS)]


def _env(tmp_path: Path) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", XDG_CONFIG_HOME=str(tmp_path / "cfg"),
               XDG_DATA_HOME=str(tmp_path / "data"))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(Path(__file__).resolve().parents[1]),
                                                      env.get("PYTHONPATH")]))
    return env


def _wait_until(condition, what: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert proc.poll() is None, f"exited {proc.returncode} before {what}"
        assert time.monotonic() < deadline, f"no {what} within {WAIT_S:g} s"
        time.sleep(0.05)


def _stop(proc: subprocess.Popen, signum: int) -> tuple[str, str]:
    proc.send_signal(signum)
    try:
        return proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("how", [
    ["--transport", "mavlink", "udpin:127.0.0.1:{port}"],
    ["--count", "2", "--transport", "mavlink", "udpin:127.0.0.1:{port}"],
    ["--transport", "dsp", "--port", "pty"],
], ids=["mavlink", "fleet", "dsp"])
@pytest.mark.parametrize("signum", STOP_SIGNALS, ids=lambda s: s.name)
def test_sitl_recording_leaves_the_stop_signals_to_its_main_thread(tmp_path, how, signum):
    rrd = tmp_path / "flight.rrd"
    how = [a.format(port=free_udp_ports(2)) for a in how]
    proc = subprocess.Popen([sys.executable, "-m", "sitl.runtime.cli", *how, "--record", str(rrd)],
                            cwd=tmp_path, env=_env(tmp_path), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # running: the recording's file writer is up (after the transport's threads and the SDK's runtime)
        _wait_until(lambda: "file_writer" in {name for name, _ in _threads(proc.pid).values()},
                    "recording thread", proc)
        takers = _takers(proc.pid)
        assert len(_threads(proc.pid)) > 5  # the transport's, the recorder's and the SDK's threads
    finally:
        out, err = _stop(proc, signum)
    assert takers == [], err
    assert proc.returncode == 0, err
    assert f"stopped (signal {signum.name})" in err


def test_the_bridge_asleep_in_its_script_stops_at_once_on_sigint(tmp_path):
    env = _env(tmp_path)
    sim = subprocess.Popen([sys.executable, "-m", "sitl.runtime.cli", "--transport", "dsp", "--port", "pty"],
                           cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True)
    try:
        first = sim.stdout.readline()
        assert first.startswith("DSP pseudo-terminal: "), first
        bridge = subprocess.Popen([sys.executable, "-m", "tools.cli", "bridge", "--port", first.split(": ", 1)[1].strip(),
                                   "--state-every", "0", "-c", "ping 1; sleep 600"], cwd=tmp_path, env=env,
                                  stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert bridge.stdout.readline().startswith("ack PING")  # its reader thread is up, the script sleeping
        takers = _takers(bridge.pid)
        _, err = _stop(bridge, signal.SIGINT)  # within WAIT_S, not the 600 s of its sleep
    finally:
        _stop(sim, signal.SIGTERM)
    assert takers == []
    assert bridge.returncode == 130, err
    assert err.splitlines() == ["sitl-tools bridge: stopped by signal SIGINT"]  # said in one line
