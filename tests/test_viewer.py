"""A fresh recording opened in Rerun's real web viewer, in headless Chromium.

Marked ``viewer``; runs whenever ``chromium`` (or ``chromium-browser``, ``google-chrome``)
is on PATH, and is skipped with that reason otherwise (Debian: ``apt-get install chromium``).

The recording is served over HTTP (with ``Access-Control-Allow-Origin: *``) to the web
viewer that ``rerun --serve-web`` hosts; Chromium renders it with SwiftShader (WebGL, no
GPU) and is driven over the DevTools protocol, so the test waits on conditions, not on a
fixed time: it polls screenshots until the trail's colour shows in the 3D view, and reads
every console message the viewer wrote. It fails on any viewer warning or error about the
data (a column of the wrong type is one: the viewer skips it and says so) and when a
trail's colour never appears. A single vehicle's figure-eight and a two-vehicle fleet's
recording are opened; the last screenshot of each is saved (``viewer.png``,
``viewer_fleet.png`` in the test's folder, and in ``$HERO_VIEWER_SCREENSHOT_DIR`` if set).
"""

from __future__ import annotations

import base64
import functools
import http.server
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from model.units import Home
from sitl.core.vehicle import Waypoint
from sitl.runtime.config import load_config
from sitl.runtime.participant import Participant
from sitl.runtime.recording import Recorder
from sitl.runtime.recording import layout as L

pytestmark = [pytest.mark.viewer, pytest.mark.timeout(240)]

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)

BENIGN = (
    re.compile(r"Software rasterizer detected"),               # SwiftShader: no GPU here, as intended
    re.compile(r"Unhandled egui viewport command"),            # window decorations: not in a browser
    re.compile(r"TypeError: Failed to fetch"),                 # the viewer's calls home: no internet here
    re.compile(r"net::ERR_NAME_NOT_RESOLVED"),                 # (its hosts have names; ours are addresses)
    re.compile(r"found 0 values for .* query"),
    re.compile(r"deprecated parameters for the initialization function"),
)
"""Console messages at warning/error level that are about this browser, not the data."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(condition, timeout: float, what: str, interval: float = 0.2):
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


class _Cors(http.server.SimpleHTTPRequestHandler):
    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args):
        pass


class _DevTools:
    """The DevTools protocol over one page's websocket: commands, and the events they cause."""

    def __init__(self, ws_url: str) -> None:
        import websocket  # websocket-client (the test extra)

        self.ws = websocket.create_connection(ws_url, timeout=30, suppress_origin=True)
        self._id = 0
        self.console: list[tuple[str, str]] = []  # (level, text)

    def _take(self, msg: dict) -> None:
        method, params = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
            self.console.append((params.get("type", "log"), text))
        elif method == "Log.entryAdded":
            entry = params["entry"]
            self.console.append((entry.get("level", "info"), entry.get("text", "")))
        elif method == "Runtime.exceptionThrown":
            details = params["exceptionDetails"]
            self.console.append(("error", details.get("exception", {}).get("description") or details.get("text", "")))

    def call(self, method: str, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self._take(msg)

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        self.ws.close()


def _problems(console: list[tuple[str, str]]) -> list[str]:
    """Console messages at warning or error level that are not about this browser."""
    out = []
    for level, text in console:
        loud = level in ("warning", "error", "assert") or re.match(r"\s*(WARN|ERROR)\b", text)
        if loud and not any(p.search(text) for p in BENIGN):
            out.append(f"{level}: {text.strip()[:400]}")
    return out


def _colour_pixels(png: bytes, rgb, tolerance: int = 30) -> int:
    from PIL import Image

    with Image.open(io.BytesIO(png)) as im:
        a = np.asarray(im.convert("RGB"), dtype=np.int16)
    return int((np.abs(a - np.asarray(rgb, dtype=np.int16)).max(axis=2) <= tolerance).sum())


@pytest.fixture
def xdg(tmp_path):
    env = dict(os.environ)
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        (tmp_path / name).mkdir()
        env[name] = str(tmp_path / name)
    return env


class _TakeOff(Participant):
    """A fleet vehicle's: takes off at once and flies to ``waypoint`` (model frame, mm)."""

    def __init__(self, waypoint) -> None:
        self.waypoint = waypoint

    def start(self, sim) -> None:
        sim.vehicle.take_off()
        sim.vehicle.push_waypoint(self.waypoint)


needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (Debian: apt-get install chromium)")


@needs_chromium
def test_a_figure_eight_opens_in_the_web_viewer_with_its_trail_and_no_warning(tmp_path, xdg, monkeypatch):
    from tools.fly import fly_pattern

    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(name, xdg[name])
    rrd = tmp_path / "fig8.rrd"
    assert fly_pattern(load_config(None), pattern="figure8", participants=[Recorder(rrd)]).completed
    _open_in_viewer(rrd, tmp_path, xdg, [L.TRAIL_COLOR], "viewer.png")


@needs_chromium
def test_a_fleet_recording_opens_in_the_web_viewer_with_each_trail_and_no_warning(tmp_path, xdg, monkeypatch):
    """Its blueprint's views (a height per vehicle: z of each /outputs/position) and every vehicle's trail."""
    from sitl.runtime.config import Config
    from sitl.runtime.fleet import Fleet, build_fleet
    from sitl.runtime.fleet_recording import FleetRecorder

    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(name, xdg[name])
    rrd = tmp_path / "fleet.rrd"
    members = build_fleet(Config().override("fleet", count=2, spacing_m=10.0), base_home=Home(37.4106, -6.0023, 0.0))
    riders = [[_TakeOff(Waypoint(6000.0, 0.0, 5000.0, 0.0, speed_mm_s=1500.0))],
              [_TakeOff(Waypoint(-6000.0, 0.0, 4000.0, 0.0, speed_mm_s=1500.0))]]
    Fleet(members, None, riders, [FleetRecorder(rrd)], duration_s=25.0).run()
    _open_in_viewer(rrd, tmp_path, xdg, L.VEHICLE_COLORS[:2], "viewer_fleet.png")


def _open_in_viewer(rrd: Path, tmp_path: Path, xdg: dict, colours, screenshot: str) -> None:
    """Serve ``rrd`` to Rerun's web viewer in headless Chromium; wait until each of ``colours`` (the
    trails') shows, then for the picture to settle; fail on any viewer warning or error. The last
    screenshot is saved as ``screenshot`` in ``tmp_path`` (and in $HERO_VIEWER_SCREENSHOT_DIR if set)."""
    files = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Cors, directory=str(rrd.parent)))
    threading.Thread(target=files.serve_forever, daemon=True).start()
    grpc_port, web_port = _free_port(), _free_port()
    rerun_exe = shutil.which("rerun")
    viewer = subprocess.Popen([*([rerun_exe] if rerun_exe else [sys.executable, "-m", "rerun"]), "--serve-web",
                               "--bind", "127.0.0.1", "--port", str(grpc_port), "--web-viewer-port", str(web_port),
                               "--renderer", "webgl"], env=xdg, stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    chrome = None
    devtools = None
    try:
        def web_up():
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2) as r:
                    return r.status == 200
            except OSError:
                return False

        _wait(web_up, 30, "the web viewer's HTTP server")
        debug_port = _free_port()
        chrome = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             "--window-size=1600,1000", "--hide-scrollbars", f"--remote-debugging-port={debug_port}",
             f"--user-data-dir={tmp_path / 'chromium-profile'}", "--no-first-run", "about:blank"],
            env=xdg, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

        def page_ws():
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{debug_port}/json/list", timeout=2) as r:
                    pages = [t for t in json.load(r) if t.get("type") == "page"]
            except OSError:
                return None
            return pages[0]["webSocketDebuggerUrl"] if pages else None

        devtools = _DevTools(_wait(page_ws, 30, "Chromium's DevTools endpoint"))
        for domain in ("Runtime", "Log", "Page"):
            devtools.call(f"{domain}.enable")
        file_url = f"http://127.0.0.1:{files.server_address[1]}/{rrd.name}"
        devtools.call("Page.navigate", url=f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(file_url, safe='')}"
                                           f"&renderer=webgl")
        shot = [b""]

        def trail_drawn():
            try:
                shot[0] = devtools.screenshot()
            except RuntimeError as exc:  # the page is between two renderer processes: ask again
                if "Not attached" in str(exc):
                    return False
                raise
            return all(_colour_pixels(shot[0], colour) > 200 for colour in colours)

        def keep():
            (tmp_path / screenshot).write_bytes(shot[0])
            target = os.environ.get("HERO_VIEWER_SCREENSHOT_DIR")
            if target:
                Path(target).mkdir(parents=True, exist_ok=True)
                (Path(target) / screenshot).write_bytes(shot[0])

        try:
            _wait(trail_drawn, 120, "each trail's colour in the 3D view", interval=1.0)
        finally:
            if shot[0]:
                keep()
        # let the viewer settle: every view drawn and the picture unchanged over a second
        def settled():
            before = shot[0]
            time.sleep(1.0)  # the interval between two pictures, not a wait for a result
            shot[0] = devtools.screenshot()
            return shot[0] == before

        _wait(settled, 60, "the viewer to settle (two identical screenshots)", interval=0.0)
        keep()
        for colour in colours:
            assert _colour_pixels(shot[0], colour) > 200, colour
        problems = _problems(devtools.console)
        assert not problems, "\n".join(problems)
        assert devtools.console, "no console messages at all: the DevTools connection heard nothing"
    finally:
        if devtools is not None:
            devtools.close()
        for proc in (chrome, viewer):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        files.shutdown()
