"""SIGINT and SIGTERM reach the main thread of ``sitl`` at once, whatever it runs and records:
every other thread, the transports', the recorder's and the Rerun SDK's, blocks them
(:mod:`threads_support`; the Bridge's in ``test_user_mistakes.py``).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fleet_support import free_udp_ports
from threads_support import STOP_SIGNALS, stop_signal_takers, threads

WAIT_S = 30.0


def _env() -> dict:  # (XDG folders: conftest's, per test)
    return {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}


def _wait_until(condition, what: str, proc: subprocess.Popen, poll_s: float = 0.05) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert proc.poll() is None, f"exited {proc.returncode} before {what}"
        assert time.monotonic() < deadline, f"no {what} within {WAIT_S:g} s"
        time.sleep(poll_s)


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
    proc = subprocess.Popen([sys.executable, "-m", "sitl", *how, "--record", str(rrd)],
                            cwd=tmp_path, env=_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # running: the recording's file writer is up (after the transport's threads and the SDK's runtime)
        _wait_until(lambda: "file_writer" in {name for name, _ in threads(proc.pid).values()},
                    "recording thread", proc)
        takers = stop_signal_takers(proc.pid)
        assert len(threads(proc.pid)) > 5  # the transport's, the recorder's and the SDK's threads
    finally:
        out, err = _stop(proc, signum)
    assert takers == [], err
    assert proc.returncode == 0, err
    assert f"stopped (signal {signum.name})" in err


_HANDLER_FLOOD = """
import os, signal, sys
from sitl.runtime.clock import PacedClock
from sitl.runtime.config import Config
from sitl.runtime.simulation import Simulation, build_vehicle
from model.units import Home

config = Config()
vehicle = build_vehicle(config, home=Home(37.4106, -6.0023, 0.0))
sim = Simulation(vehicle, PacedClock(config.period_s, 200.0))
calls = []
signal.signal(signal.SIGUSR1, lambda *_: sim.call_soon(calls.append))
signal.signal(signal.SIGTERM, lambda *_: sim.stop("SIGTERM"))
print(os.getpid(), flush=True)
report = sim.run()
print(sim.stop_reason, len(calls) > 0, report.steps > 0, flush=True)
"""


def test_a_signal_handler_may_call_and_stop_a_paced_simulation_mid_wait():
    """The handlers run in the main thread between two bytecodes, often inside the paced clock's
    wait: ``call_soon`` and ``stop`` must take no lock that wait could hold (a threading.Event's
    ``set`` did, and the program hung on one SIGTERM in about one run in a few hundred). A flood of
    signals makes that window certain to be hit."""
    proc = subprocess.Popen([sys.executable, "-c", _HANDLER_FLOOD], env=_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pid = int(proc.stdout.readline())
        deadline = time.monotonic() + 3.0  # ~60,000 signals across ~4,000 waits a second (50 ms at 200x)
        while time.monotonic() < deadline and proc.poll() is None:
            for _ in range(200):
                os.kill(pid, signal.SIGUSR1)
            time.sleep(0.01)
    finally:
        out, err = _stop(proc, signal.SIGTERM)
    assert proc.returncode == 0, err[-2000:]
    assert out.split() == ["SIGTERM", "True", "True"], err[-2000:]


def _numpy_loaded(pid: int) -> bool:
    """Whether the process has mapped numpy's core extension: it is in its start-up's imports."""
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize("program", [
    ["-m", "sitl", "--transport", "none", "--speedup", "1"],
    ["-m", "sitl", "--count", "3", "--transport", "none", "--speedup", "1"],
    ["-m", "tools.cli", "fly", "--pattern", "figure8"],
], ids=["sitl", "fleet", "sitl-tools"])
@pytest.mark.parametrize("signum", STOP_SIGNALS, ids=lambda s: s.name)
def test_a_stop_signal_during_the_start_up_stops_cleanly(program, signum):
    """Sent while the program is still importing (numpy just mapped, its vehicles not built): ``sitl``
    keeps it and stops before its first step, status 0; ``sitl-tools`` stops at once with 128 + the
    signal. Neither prints a traceback or dies by the signal (as both did before they kept it)."""
    proc = subprocess.Popen([sys.executable, *program], env=_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_until(lambda: _numpy_loaded(proc.pid), "numpy's import", proc, poll_s=0.002)  # well inside it
    finally:
        out, err = _stop(proc, signum)
    assert "Traceback" not in err, err
    if program[1] == "sitl":
        assert proc.returncode == 0, err
        assert re.search(rf"stopped \(signal {signum.name}\): 0 steps", err), err
    else:
        assert proc.returncode == 128 + signum, err
        assert err.strip().splitlines()[-1] == f"sitl-tools fly: stopped by signal {signum.name}", err
