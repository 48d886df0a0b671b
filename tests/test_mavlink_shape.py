"""The shape of protocol/mavlink: small modules, and the sans-IO ones read no clock and touch no IO."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "protocol" / "mavlink"
IO_MODULES = {"transport.py", "io_loop.py", "io_channels.py", "state_store.py"}
"""The modules that own sockets, threads, files and the clocks; every other one is sans IO."""
IO_IMPORTS = {"time", "socket", "selectors", "threading", "subprocess", "serial", "os", "queue"}
MAX_LINES = 400


def _modules():
    return sorted(PACKAGE.glob("*.py"))


@pytest.mark.parametrize("path", _modules(), ids=lambda p: p.name)
def test_modules_are_small(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LINES, f"{path.name} has {lines} lines: split it by role"


@pytest.mark.parametrize("path", [p for p in _modules() if p.name not in IO_MODULES], ids=lambda p: p.name)
def test_sans_io_modules_import_no_clock_and_no_io(path):
    tree = ast.parse(path.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            imported.add(node.module.split(".")[0])
    if path.name == "dialect.py":
        imported.discard("os")  # os.environ: MAVLINK20 set before pymavlink loads, no IO
    assert not imported & IO_IMPORTS, f"{path.name} imports {sorted(imported & IO_IMPORTS)}"
