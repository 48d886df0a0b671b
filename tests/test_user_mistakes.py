"""A user's mistakes get one clear line and exit status 2 (1 for a failure at run time), never
a traceback: the invocations issue 14 found, and the ones around them."""

from __future__ import annotations

import contextlib
import os
import resource
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from threads_support import stop_signal_takers

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parent.parent


def _env(tmp_path: Path, **extra) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(ROOT), **extra}
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        (tmp_path / name).mkdir(exist_ok=True)
        env[name] = str(tmp_path / name)
    return env


def _run(tmp_path, module: str, *args, env=None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL, env=env or _env(tmp_path), **kw)


def _one_line(done: subprocess.CompletedProcess, prefix: str, *words: str) -> str:
    lines = [line for line in done.stderr.splitlines() if line.startswith(prefix)]
    assert "Traceback" not in done.stderr, done.stderr
    assert len(lines) == 1, done.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def gain_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gains")
    done = _run(folder, "tools.cli", "gains", "--out", str(folder / "kis.npz"))
    assert done.returncode == 0, done.stderr
    return folder / "kis.npz"


@pytest.mark.parametrize("args, words", [
    (["fly", "--altitude", "-3"], ["sitl-tools fly:", "--altitude -3: must be a finite height > 0 m"]),
    (["fly", "--altitude", "0"], ["sitl-tools fly:", "--altitude 0: must be a finite height > 0 m"]),
    (["fly", "--altitude", "2000"], ["sitl-tools fly:", "waypoint altitude 2000 m outside 0..1000 m"]),
    (["plot", "FIXTURE.rrd", "--out", "/proc/figs"], ["sitl-tools plot:", "/proc/figs"]),
    (["gains", "--out", "/proc/x.npz"], ["sitl-tools gains:", "/proc/x.npz"]),
    (["header", "GAINS", "--out", "/proc/x.h"], ["sitl-tools header:", "/proc/x.h:"]),
    (["experiment", "hover", "--duration", "2", "--out", "/proc/x.csv"], ["sitl-tools experiment:", "/proc/x.csv:"]),
])
def test_the_tracebacks_issue_14_found_are_one_line_and_exit_2(tmp_path, gain_file, args, words):
    if "FIXTURE.rrd" in args:
        rec = tmp_path / "line.rrd"
        assert _run(tmp_path, "tools.cli", "fly", "--pattern", "line", "--size", "2", "--record", str(rec)).returncode == 0
        args = [str(rec) if a == "FIXTURE.rrd" else a for a in args]
    args = [str(gain_file) if a == "GAINS" else a for a in args]
    done = _run(tmp_path, "tools.cli", *args)
    assert done.returncode == 2, done.stderr
    _one_line(done, "sitl-tools ", *words)


@pytest.mark.parametrize("args, words", [
    (["--transport", "dsp", "--flavour", "px4", "--duration", "1"], ["--flavour px4 is only for --transport mavlink"]),
    (["--port", "pty", "--duration", "1"], ["--port is only for --transport dsp"]),
    (["--heading", "abc"], ["argument --heading: 'abc' is not a number"]),
    (["--transport", "none", "--rerun", "--duration", "1"], ["--rerun: no display"]),
    (["--count", "2", "--transport", "none", "--rerun", "--duration", "1"], ["--rerun: no display"]),
    (["--config", sys.executable, "--transport", "none", "--duration", "1"], ["not a text file"]),
    (["--scenario", sys.executable, "--transport", "none", "--duration", "1"], ["not a text file"]),
    (["--transport", "mavlink", "--state", "nodir/s.json", "--duration", "1"], ["state file nodir/s.json"]),
    (["--transport", "mavlink", "--state", "/proc/x.json", "--duration", "1"], ["state file /proc/x.json"]),
])
def test_sitl_mistakes_are_one_line_and_exit_2(tmp_path, args, words):
    env = _env(tmp_path)
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    done = _run(tmp_path, "sitl", *args, env=env)
    assert done.returncode == 2, done.stderr
    line = _one_line(done, "sitl", *words)
    assert "_finite" not in line


_SPEC = '[campaign]\nruns = 2\nseed = 1\n[mission]\npattern = "line"\n'
_MISSION = "QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t37.4106\t-6.0023\t-50\t1\n"


@pytest.mark.parametrize("files, args, status, words", [
    ({}, ["fly", "--config", "BINARY"], 2, ["sitl-tools fly:", "not a text file"]),
    ({}, ["campaign", "BINARY"], 2, ["sitl-tools campaign:", "not a text file"]),
    ({"s.toml": _SPEC.replace('pattern = "line"', 'file = "BINARY"')}, ["campaign", "s.toml"], 2,
     ["not a text file"]),
    ({"s.toml": _SPEC + 'scenario = "BINARY"\n'}, ["campaign", "s.toml"], 2, ["not a text file"]),
    ({}, ["bridge", "--port", "/dev/null", "--script", "BINARY"], 2, ["sitl-tools bridge:", "not a text file"]),
    ({}, ["bridge", "--port", "/dev/null", "--baud", "0", "-c", "ping"], 2, ["sitl-tools bridge:", "--baud 0"]),
    ({}, ["identify", "hover="], 2, ["sitl-tools identify:", "hover=: no flight log after '='"]),
    ({"s.toml": _SPEC}, ["campaign", "s.toml", "--run", "1", "--out", "c"], 2,
     ["sitl-tools campaign:", "--run 1 flies one run alone", "--out is for a campaign"]),
    ({}, ["bridge", "--port", "/dev/null", "--state-every", "-1", "-c", "ping"], 2,
     ["sitl-tools bridge:", "--state-every -1"]),
    ({}, ["fly", "--altitude", "nan"], 2, ["sitl-tools fly:", "--altitude nan"]),
    ({}, ["fly", "--timeout", "0"], 2, ["sitl-tools fly:", "--timeout 0"]),
    ({}, ["fly", "--timeout", "-1"], 2, ["sitl-tools fly:", "--timeout -1"]),
    ({}, ["fly", "--size", "1e7"], 2, ["sitl-tools fly:", "more than 20000 m from home"]),
    ({}, ["fly", "--timeout", "1e12"], 1, ["sitl-tools fly:", "out of memory"]),
    ({}, ["fly", "--kappa-file", "GAINS", "--law", "seed"], 2, ["sitl-tools fly:", "the lqi law", "seed"]),
    ({}, ["plot", "FIXTURE.rrd", "--dpi", "100000"], 2, ["sitl-tools plot:", "--dpi 100000"]),
    ({"s.toml": _SPEC + '[config.set]\n"wind.nope" = 3\n'}, ["campaign", "s.toml"], 2,
     ["[config.set]", "'wind.nope' is not a configuration key"]),
    ({"s.toml": _SPEC + '[config.set]\n"wind.speed_m_s" = "fast"\n'}, ["campaign", "s.toml"], 2,
     ["[wind] speed_m_s = 'fast': expected a number"]),
    ({"s.toml": _SPEC}, ["campaign", "s.toml", "--out", "c", "--backend", "dask", "--scheduler", "garbage"], 2,
     ["--scheduler garbage"]),
    ({"s.toml": _SPEC.replace('pattern = "line"', 'file = "m.txt"'), "m.txt": _MISSION},
     ["campaign", "s.toml", "--out", "c", "--workers", "1"], 2, ["waypoint altitude -50 m"]),
])
def test_the_mistakes_a_newcomer_found_are_one_line(tmp_path, gain_file, files, args, status, words):
    names = {"BINARY": sys.executable, "GAINS": str(gain_file)}
    for name, text in files.items():
        (tmp_path / name).write_text(text.replace("BINARY", sys.executable))
    if "FIXTURE.rrd" in args:
        names["FIXTURE.rrd"] = str(tmp_path / "line.rrd")
        assert _run(tmp_path, "tools.cli", "fly", "--pattern", "line", "--size", "2", "--record",
                    names["FIXTURE.rrd"]).returncode == 0
    done = _run(tmp_path, "tools.cli", *(names.get(a, a) for a in args))
    assert done.returncode == status, done.stderr
    _one_line(done, "sitl-tools ", *words)


def test_output_cut_short_by_its_reader_is_not_a_traceback(tmp_path):
    for args in (["linearize"], ["campaign", str(ROOT / "bench/campaigns/figure8_quick.toml"), "--run", "1"]):
        proc = subprocess.Popen([sys.executable, "-m", "tools.cli", *args], cwd=tmp_path, env=_env(tmp_path),
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        proc.stdout.read(1)
        proc.stdout.close()  # as `| head -c 1` does
        err = proc.stderr.read().decode()
        assert proc.wait(timeout=120) == 0, err
        assert "Traceback" not in err and "BrokenPipe" not in err, err


@contextlib.contextmanager
def _dsp_simulator(tmp_path: Path, env: dict):
    """``sitl --transport dsp --port pty`` running: (its process, the pseudo-terminal's path); stopped after."""
    sim = subprocess.Popen([sys.executable, "-m", "sitl", "--transport", "dsp", "--port", "pty"],
                           cwd=tmp_path, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True)
    try:
        first = sim.stdout.readline()
        assert first.startswith("DSP pseudo-terminal: "), first
        yield sim, first.split(": ", 1)[1].strip()
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGTERM)
            try:
                sim.wait(timeout=30)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()


def test_the_bridge_stopped_by_a_signal_says_so_and_does_not_exit_0(tmp_path):
    env = _env(tmp_path)
    with _dsp_simulator(tmp_path, env) as (sim, path):
        bridge = subprocess.Popen([sys.executable, "-m", "tools.cli", "bridge", "--port", path, "--state-every", "0",
                                   "-c", "ping 1; sleep 600"], cwd=tmp_path, env=env, stdin=subprocess.DEVNULL,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert bridge.stdout.readline().startswith("ack PING")  # its reader thread is up, the script asleep
        takers = stop_signal_takers(bridge.pid)  # none: the signal wakes the sleep, not a reader thread
        bridge.send_signal(signal.SIGINT)
        out, err = bridge.communicate(timeout=30)  # not the 600 s of its sleep
    assert takers == []
    assert bridge.returncode == 130, err
    _one_line(subprocess.CompletedProcess(bridge.args, bridge.returncode, out, err), "sitl-tools bridge:",
              "stopped by signal SIGINT")


def test_a_viewer_that_is_not_there_is_refused_at_once(tmp_path):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    from sitl.runtime.participant import UserError
    from sitl.runtime.recording import Recorder

    t0 = time.monotonic()
    with pytest.raises(UserError, match=rf"--rerun-connect 127.0.0.1:{port}: no Rerun viewer answers there"):
        Recorder(connect=f"127.0.0.1:{port}")
    assert time.monotonic() - t0 < 5.0  # bounded (0.5 s probe), not the gRPC client's retries
    for fleet in ([], ["--count", "2"]):  # a fleet's recorder checks its viewer as the single vehicle's does
        done = _run(tmp_path, "sitl", *fleet, "--transport", "none", "--rerun-connect",
                    f"127.0.0.1:{port}", "--duration", "1")
        assert done.returncode == 2
        _one_line(done, "sitl:", "no Rerun viewer answers there")


@pytest.mark.parametrize("fleet", [[], ["--count", "2"]], ids=["one vehicle", "fleet"])
def test_a_recording_that_fails_mid_run_exits_1_in_one_line(tmp_path, fleet):
    limit = 300_000  # bytes a file may grow to: the recording fails like a full disk

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    done = subprocess.run([sys.executable, "-m", "sitl", *fleet, "--transport", "none", "--speedup", "0",
                           "--duration", "600", "--record", str(tmp_path / "big.rrd")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL, env=_env(tmp_path),
                          preexec_fn=small_files)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert "sitl: the recording failed:" in done.stderr
    assert "stopped (recording failed:" in done.stderr  # the run stopped: nobody flies unrecorded


def test_the_bridge_says_so_when_the_simulator_goes_away(tmp_path):
    env = _env(tmp_path)
    with _dsp_simulator(tmp_path, env) as (sim, path):
        bridge = subprocess.Popen([sys.executable, "-m", "tools.cli", "bridge", "--port", path, "--state-every", "0"],
                                  cwd=tmp_path, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        bridge.stdin.write("ping 1\n")
        bridge.stdin.flush()
        assert bridge.stdout.readline().startswith("ack PING")  # the link works
        sim.send_signal(signal.SIGTERM)
        assert sim.wait(timeout=30) == 0
        out, err = bridge.communicate("ping 2\nping 3\n", timeout=60)
    assert bridge.returncode == 1, err
    assert "Traceback" not in err
    assert "link closed" in err or "the link closed" in err


def test_help_texts_carry_no_rest_markup(tmp_path):
    for sub in ("gains", "header", "identify", "experiment", "linearize", "validate-linear", "bridge", "plot"):
        done = _run(tmp_path, "tools.cli", sub, "--help")
        assert done.returncode == 0, (sub, done.stderr)
        for markup in (":class:", ":func:", ":mod:", ":meth:", "``"):
            assert markup not in done.stdout, (sub, markup)
