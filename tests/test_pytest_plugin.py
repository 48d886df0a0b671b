"""The pytest plugin as a ground-software project meets it: a throwaway project outside the
repository, whose only test (README's example, ``examples/test_ground_station.py``) flies a
three-item mission with pymavlink and takes off over the DSP pty using the plugin's fixtures,
run with pytest in its own process.

The plugin is found the way an installed hero-sitl offers it: through the ``pytest11`` entry
point that pyproject.toml declares (written here into a distribution's metadata on the
project's path, since this test must not reinstall the package), never with ``-p``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "test_ground_station.py"

pytestmark = pytest.mark.timeout(300)


def _project(tmp_path: Path, test_source: str) -> tuple[Path, dict]:
    """A project folder with one test file, and an environment where hero-sitl is 'installed'."""
    entry = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["pytest11"]
    site = tmp_path / "site"
    dist = site / "hero_sitl_under_test-0.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: hero-sitl-under-test\nVersion: 0.0\n")
    (dist / "entry_points.txt").write_text("[pytest11]\n" + "".join(f"{k} = {v}\n" for k, v in entry.items()))
    project = tmp_path / "ground-station"
    project.mkdir()
    (project / "test_ground_station.py").write_text(test_source)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)]), "OPENBLAS_NUM_THREADS": "1"}
    for name in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        (tmp_path / name).mkdir()
        env[name] = str(tmp_path / name)
    env.pop("PYTEST_ADDOPTS", None)
    env.pop("PYTEST_PLUGINS", None)
    return project, env


def _pytest(project: Path, env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                          cwd=project, env=env, capture_output=True, text=True, timeout=280,
                          stdin=subprocess.DEVNULL)


def test_the_pytest11_entry_point_names_the_plugin_module():
    entry = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["pytest11"]
    assert entry == {"hero_sitl": "sitl.runtime.pytest_plugin"}
    assert (ROOT / "sitl" / "runtime" / "pytest_plugin.py").exists()


def test_readme_example_runs_in_a_throwaway_project(tmp_path):
    readme = (ROOT / "README.md").read_text()
    assert EXAMPLE.read_text().strip() in readme, "README shows examples/test_ground_station.py as it is"
    project, env = _project(tmp_path, EXAMPLE.read_text())
    assert not str(project).startswith(str(ROOT))
    done = _pytest(project, env)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "1 passed" in done.stdout
    assert not (project / "sitl-recordings").exists()  # a passing test keeps no recording


def test_a_failing_test_keeps_its_recording_and_names_it(tmp_path):
    source = ("def test_takes_off_and_fails(sitl_dsp):\n"
              "    assert sitl_dsp.link.dsp_port.startswith('/dev/')\n"
              "    sitl_dsp.call(lambda v: v.take_off())\n"
              "    assert False, 'a deliberate failure'\n")
    project, env = _project(tmp_path, source)
    done = _pytest(project, env, "-rA")
    assert done.returncode == 1, done.stdout[-4000:] + done.stderr[-2000:]
    kept = sorted((project / "sitl-recordings").glob("*.rrd"))
    assert len(kept) == 1 and kept[0].stat().st_size > 0
    assert f"recording kept: {kept[0]}" in done.stdout
    from sitl.runtime.recording import read_recording

    rec = read_recording(kept[0])
    assert not rec.truncated
    assert any("mode landed -> taking_off" in text for _, _, _, text in rec.events())
