"""Helpers of the campaign tests: a small spec, the CLI in a subprocess, worker processes of a process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TOOLS = [sys.executable, "-m", "tools.cli"]

SMALL_SPEC = """\
[campaign]
runs = {runs}
seed = 7
shard_size = {shard_size}

[mission]
pattern = "figure8"
speed_m_s = 1.0
size_m = 8.0

[[parameters]]
keys = ["model.k1", "model.k2", "model.E3", "model.E9"]
apply = "scale"
dist = "uniform"
low = 0.9
high = 1.1

[[parameters]]
key = "disturbance.gust_mm_s2"
dist = "uniform"
low = 0.0
high = 9000.0

[[parameters]]
key = "dsp.period_ms"
dist = "choice"
values = [50, 50, 40]

[plots]
failure_map = ["model.E3.scale", "disturbance.gust_mm_s2"]
"""


def write_spec(folder: Path, runs: int = 24, shard_size: int = 5, name: str = "spec.toml") -> Path:
    path = folder / name
    path.write_text(SMALL_SPEC.format(runs=runs, shard_size=shard_size), encoding="utf-8")
    return path


def campaign(*args, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    return subprocess.run([*TOOLS, "campaign", *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, env=env, **kw)


def children(pid: int) -> list[int]:
    """The direct child processes of ``pid`` (from /proc)."""
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""
