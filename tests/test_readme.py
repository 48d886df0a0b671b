"""Every command of README.md runs as written, in order, from a fresh clone, and exits as README says.

The tracked files are copied into a temporary folder (what ``git clone`` gives) and each
line of each ``sh`` block runs there with bash, in README's order (later commands use the
files earlier ones made). ``sitl`` and ``sitl-tools`` on PATH are this checkout's (small
wrappers: the test must not reinstall the package). A simulator started without
``--duration`` is a server: it is run until it is up, then stopped with Ctrl+C (SIGINT),
and must exit 0 as README says. ``sitl-tools bridge --port /dev/pts/5`` runs against a
simulator started as README's DSP section does, with the path it printed. README's Python
block (the Simulator API) runs too; its example test runs in tests/test_pytest_plugin.py.

Not run, and why (:data:`EXCLUDED`): the whole test suite (this test is part of it), a
serial device (``/dev/ttyUSB0``), a window (``rerun FILE``) and an interactive MAVProxy session.
"""

from __future__ import annotations

import os
import re
import signal
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.timeout(900)

EXCLUDED = {
    "python -m pytest": "runs the whole test suite, which this test is part of",
    "/dev/ttyUSB0": "needs a serial device",
    "rerun fig8.rrd": "opens a viewer window (needs a display); tests/test_viewer.py opens the file in a browser",
    "mavproxy.py": "an interactive MAVProxy session (tests/test_mavlink_mavproxy.py scripts one)",
}
"""A piece of a command line -> why that command is not run here."""

PTY_IN_README = "/dev/pts/5"


def _blocks(kind: str) -> list[str]:
    return re.findall(rf"```{kind}\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


def _without_comment(line: str) -> str:
    """The command with its trailing ``# comment`` removed (a ``#`` inside quotes is kept)."""
    quote = None
    for i, c in enumerate(line):
        if quote:
            quote = None if c == quote else quote
        elif c in "'\"":
            quote = c
        elif c == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i].rstrip()
    return line.rstrip()


def _commands() -> list[str]:
    out = []
    for block in _blocks("sh"):
        for line in block.splitlines():
            command = _without_comment(line)
            if command:
                out.append(command)
    return out


def _excluded(command: str) -> str | None:
    return next((why for piece, why in EXCLUDED.items() if piece in command), None)


def _runnable(command: str) -> str:
    """The command as the test runs it: ``pip install ... &&`` dropped (the checkout is on the path)."""
    return re.sub(r"^pip install [^&]*&&\s*", "", command)


def _is_server(command: str) -> bool:
    """A simulator that runs until stopped (no --duration, not --print-config)."""
    last = command.split("&&")[-1].strip()
    return (last == "sitl" or last.startswith("sitl ")) and "--duration" not in last and "--print-config" not in last


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """The tracked files of the checkout in a fresh folder, and an environment running this checkout."""
    base = tmp_path_factory.mktemp("readme")
    folder = base / "hero-sitl"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        src = ROOT / name
        if src.is_file():
            dst = folder / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    bin_dir = base / "bin"
    bin_dir.mkdir()
    for exe, module in (("sitl", "sitl"), ("sitl-tools", "tools.cli")):
        (bin_dir / exe).write_text(f"#!/bin/sh\nexec {sys.executable} -m {module} \"$@\"\n")
        (bin_dir / exe).chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": str(folder),
           "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        (base / name).mkdir()
        env[name] = str(base / name)
    env.pop("DISPLAY", None)
    return folder, env


def _wait_for(proc: subprocess.Popen, stream_lines: list, pattern: str, timeout: float) -> re.Match:
    deadline = time.monotonic() + timeout
    rx = re.compile(pattern)
    while time.monotonic() < deadline:
        for line in stream_lines:
            m = rx.search(line)
            if m:
                return m
        if proc.poll() is not None:
            raise AssertionError(f"exited {proc.returncode} before {pattern!r}: {''.join(stream_lines)[-2000:]}")
        time.sleep(0.05)
    raise AssertionError(f"no {pattern!r} within {timeout:g} s: {''.join(stream_lines)[-2000:]}")


class _Server:
    """A README simulator line run in the background; its standard error collected line by line."""

    def __init__(self, command: str, folder: Path, env: dict) -> None:
        import threading

        self.command = command
        # its own process group: Ctrl+C reaches the whole line (bash and, after an '&&', the simulator)
        self.proc = subprocess.Popen(["bash", "-c", command], cwd=folder, env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(self.proc.stdout.readline, "")),
                                        daemon=True)
        self._reader.start()

    def up(self) -> None:
        _wait_for(self.proc, self.lines, r"sitl INFO: HERO ", 60)

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(f"{self.command!r} did not stop on Ctrl+C")


def test_readme_lists_what_it_cannot_run_here():
    commands = _commands()
    assert len(commands) > 25
    skipped = [c for c in commands if _excluded(c)]
    assert {why for why in map(_excluded, skipped)} == set(EXCLUDED.values()), "EXCLUDED names a command README has"
    assert any(PTY_IN_README in c for c in commands)


def test_every_readme_command_runs_as_written(clone):
    folder, env = clone
    results = []
    bridge_sim = None
    try:
        for command in _commands():
            if _excluded(command):
                continue
            run = _runnable(command)
            if PTY_IN_README in run:
                if bridge_sim is None:  # as README's DSP section starts it
                    bridge_sim = _Server("sitl --transport dsp --port pty", folder, env)
                    bridge_sim.up()
                path = _wait_for(bridge_sim.proc, bridge_sim.lines, r"DSP pseudo-terminal: (/dev/\S+)", 30).group(1)
                run = run.replace(PTY_IN_README, path)
            if _is_server(run):
                server = _Server(run, folder, env)
                server.up()
                code = server.stop()
                results.append((command, code, "".join(server.lines)[-1500:]))
                continue
            done = subprocess.run(["bash", "-c", run], cwd=folder, env=env, stdin=subprocess.DEVNULL,
                                  capture_output=True, text=True, timeout=300)
            results.append((command, done.returncode, (done.stdout + done.stderr)[-1500:]))
    finally:
        if bridge_sim is not None:
            bridge_sim.stop()
    failed = [f"{c!r} exited {code}:\n{out}" for c, code, out in results if code != 0]
    assert not failed, "\n\n".join(failed)
    assert len(results) >= 25
    for made in ("flight.rrd", "fig8.rrd", "figs/positions.png", "fig8.gif", "long.rrd", "real.rrd", "alone.rrd",
                 "my.toml", "kis.npz", "Kis.h", "vehicle.toml", "identified.toml"):
        assert (folder / made).exists(), made
    tracebacks = [c for c, _, out in results if "Traceback" in out]
    assert not tracebacks, tracebacks


def test_readme_python_api_block_runs(clone):
    folder, env = clone
    blocks = [b for b in _blocks("python") if "from sitl.runtime.api import Simulator" in b]
    assert len(blocks) == 1
    done = subprocess.run([sys.executable, "-c", blocks[0]], cwd=folder, env=env, stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    assert re.search(r"udpout:127\.0\.0\.1:\d+ /dev/\S+", done.stdout), done.stdout
    assert (folder / "run.rrd").stat().st_size > 0


def test_the_mission_files_load_and_fly_the_same_route():
    from pymavlink import mavwp

    routes = {}
    for flavour in ("px4", "ardupilot"):
        loader = mavwp.MAVWPLoader()
        count = loader.load(str(ROOT / "examples" / f"mission-{flavour}.txt"))
        items = [loader.wp(i) for i in range(count)]
        if flavour == "ardupilot":
            assert items[0].command == 16 and items[0].frame == 0  # the home slot
            items = items[1:]
        assert items[0].command == 22  # NAV_TAKEOFF first
        routes[flavour] = [(round(w.x, 7), round(w.y, 7), w.z) for w in items[1:]]
    assert routes["px4"] == routes["ardupilot"] and len(routes["px4"]) == 3
