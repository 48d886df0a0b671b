"""Shared test set-up: one BLAS thread, no test touches the user's home config, and the
constants, factories and helpers the vehicle, flight, DSP and fleet tests share
(a vehicle stepped with its DSP session; a subprocess whose output is waited on).

Tests import the helpers by name (``from conftest import HOME, make_vehicle,
run_until``): pytest puts ``tests/`` on the path, and this module is loaded
once, before any test module.
"""

import os
import re
import subprocess
import threading
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads (see README)
if not os.environ.get("HERO_SITL_KERNEL_CACHE"):  # one kernel build for the session and its subprocesses,
    import tempfile  # which point XDG_CACHE_HOME elsewhere

    os.environ["HERO_SITL_KERNEL_CACHE"] = tempfile.mkdtemp(prefix="hero-sitl-kernel-")

import pytest

from model.units import Home

HOME = Home(37.4106, -6.0023, 0.0)
"""Where every test vehicle starts: the source's test field (lat, lon in degrees, alt in m)."""

WAIT_S = 10.0
"""Wall seconds: the bound of every wait on a condition in the tests with threads, ports or processes."""


@pytest.fixture(scope="session", autouse=True)
def compiled_kernel():
    """Build the compiled kernel once, before the tests' subprocesses would each build it."""
    from model.kernel.build import KernelUnavailable, load_library

    try:
        load_library()
    except KernelUnavailable:  # no compiler: every vehicle flies in Python (the same numbers)
        pass


def make_config(model="marvin", capacity=None, **sim):
    """The default configuration with ``[sim] model`` (and other ``[sim]`` keys) and, if given, the buffer capacity."""
    from sitl.runtime.config import Config

    config = Config().override("sim", model=model, **sim)
    return config if capacity is None else config.override("dsp", buffer_capacity=capacity)


_DESIGNS: dict = {}


def design_controller_cached(law: str):
    """A fresh Python controller of ``law`` (the design, the slow part, done once per law and session)."""
    from model.marvin import design_controller
    from sitl.runtime.config import Config

    config = Config().override("sim", kernel="python").override("control", law=law)
    if law not in _DESIGNS:
        _DESIGNS[law] = design_controller(config.model, config.control, config.period_s)
    python = _DESIGNS[law]
    python.reset(config.model.hover_inputs)
    return python


def make_vehicle(model="marvin", capacity=None, *, config=None, **sim):
    """A vehicle on the ground at :data:`HOME`: from ``config``, or from :func:`make_config`'s arguments."""
    from sitl.runtime.simulation import build_vehicle

    return build_vehicle(config if config is not None else make_config(model, capacity, **sim), home=HOME)


def run_until(vehicle, condition, timeout_s):
    """Step ``vehicle`` in lockstep until ``condition(vehicle)``; its events on the way.

    Fails if ``timeout_s`` of simulated time pass first.
    """
    deadline = vehicle.time_s + timeout_s
    events = []
    while not condition(vehicle):
        assert vehicle.time_s < deadline, f"condition not met within {timeout_s} s simulated"
        vehicle.step()
        events += vehicle.take_events()
    return events


@pytest.fixture(autouse=True)
def _isolated_xdg(tmp_path_factory, monkeypatch):
    """Rerun's CLI and SDK keep config and analytics under XDG folders: point them at a temp dir."""
    base = tmp_path_factory.getbasetemp() / "xdg"
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        path = base / name.lower()
        path.mkdir(parents=True, exist_ok=True)
        monkeypatch.setenv(name, str(path))
    monkeypatch.setenv("RERUN_STRICT", "0")


def step(vehicle, session, n=1):
    """Step ``vehicle`` ``n`` times in lockstep with its DSP ``session``; what the session sent."""
    out = []
    for _ in range(n):
        vehicle.step()
        session.after_step(vehicle.take_events())
        out += session.take_outgoing()
    return out


def step_until(vehicle, session, condition, timeout_s):
    """:func:`step` until ``condition(vehicle)``; fail if ``timeout_s`` simulated seconds pass first."""
    out = []
    deadline = vehicle.time_s + timeout_s
    while not condition(vehicle):
        assert vehicle.time_s < deadline, f"not within {timeout_s} s simulated"
        out += step(vehicle, session)
    return out


class Process:
    """A subprocess whose output lines are collected by threads and waited on with a condition."""

    def __init__(self, args, stdin=subprocess.PIPE, env=None, wait_s=WAIT_S):
        self.wait_s = wait_s
        """The bound of every wait that names none (wall seconds)."""
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1", **(env or {}))
        self.p = subprocess.Popen(args, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=env)
        self.lines = {"out": [], "err": []}
        self.cond = threading.Condition()
        self.threads = [threading.Thread(target=self._collect, args=(name, stream), daemon=True)
                        for name, stream in (("out", self.p.stdout), ("err", self.p.stderr))]
        for t in self.threads:
            t.start()

    def _collect(self, name, stream):
        for line in stream:
            with self.cond:
                self.lines[name].append(line.rstrip("\n"))
                self.cond.notify_all()
        with self.cond:
            self.lines[name].append(None)  # end of stream
            self.cond.notify_all()

    def wait_line(self, name, pattern, timeout=None):
        """The first line of std``name`` matching ``pattern`` (AssertionError after ``timeout``)."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + (self.wait_s if timeout is None else timeout)
        with self.cond:
            while True:
                for line in self.lines[name]:
                    if line is not None and regex.search(line):
                        return line
                left = deadline - time.monotonic()
                assert left > 0 and None not in self.lines[name], \
                    f"no {pattern!r} on std{name}: {self.lines[name]}"
                self.cond.wait(left)

    def wait_lines(self, name, pattern, count, timeout=None):
        """The first ``count`` lines of std``name`` matching ``pattern`` (AssertionError after ``timeout``)."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + (self.wait_s if timeout is None else timeout)
        with self.cond:
            while True:
                found = [line for line in self.lines[name] if line is not None and regex.search(line)]
                if len(found) >= count:
                    return found[:count]
                left = deadline - time.monotonic()
                assert left > 0 and None not in self.lines[name], \
                    f"no {count} x {pattern!r} on std{name}: {self.lines}"
                self.cond.wait(left)

    def send(self, text):
        self.p.stdin.write(text)
        self.p.stdin.flush()

    def finish(self, timeout=None):
        """Its exit status once it exits (AssertionError with what it printed, and killed, after ``timeout``)."""
        timeout = self.wait_s if timeout is None else timeout
        try:
            rc = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"still running after {timeout:g} s; it printed {self.lines}") from None
        for t in self.threads:
            t.join(timeout)
        return rc

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(self.wait_s)
