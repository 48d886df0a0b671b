"""The layers of the tree and the imports allowed between them (README, "Layout").

Every ``import`` in every module -- at the top or inside a function -- is read
from the source and checked against the rules of its layer:

* ``model/`` (physics and control) imports no simulator, protocol or tool;
* ``sitl/core/`` (the vehicle core) imports only ``model/`` and itself, and no
  IO library (pyserial, pymavlink, rerun);
* ``protocol/`` imports the core, ``model.units`` (frames and units, no
  physics) and, of the runtime, only the participant interface;
* ``sitl/runtime/`` may use everything below it, but no tool.

And, run for real: ``tools/bridge.py`` (the ground side) works without
importing numpy, and starting the simulator imports neither python-control
nor matplotlib (``test_config_cli``).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIRST_PARTY = ("sitl", "protocol", "model", "tools", "bench")
IO_LIBRARIES = ("serial", "pymavlink", "rerun", "pyarrow", "matplotlib", "control", "mavsdk")


def _modules(folder: str):
    for path in sorted((ROOT / folder).rglob("*.py")):
        yield path, ".".join(path.relative_to(ROOT).with_suffix("").parts)


def _imports(path: Path, module: str) -> list[str]:
    """Every module ``path`` imports, as absolute dotted names (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module.rsplit(".", 1)[0] if path.name != "__init__.py" else module
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                names.append(".".join(base + ([node.module] if node.module else [])))
            else:
                names.append(node.module)
    return names


def _violations(folder: str, allowed) -> list[str]:
    bad = []
    for path, module in _modules(folder):
        for name in _imports(path, module):
            top = name.split(".")[0]
            if (top in FIRST_PARTY or top in IO_LIBRARIES) and not allowed(name):
                bad.append(f"{path.relative_to(ROOT)} imports {name}")
    return bad


def _within(name: str, *prefixes: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_model_imports_nothing_of_the_simulator():
    assert _violations("model", lambda n: _within(n, "model")) == []


def test_the_core_imports_only_the_model():
    assert _violations("sitl/core", lambda n: _within(n, "model", "sitl.core")) == []


def test_protocols_import_the_core_and_the_participant_interface_only():
    allowed = ("protocol", "sitl.core", "sitl.runtime.participant", "model.units", "serial", "pymavlink")
    assert _violations("protocol", lambda n: _within(n, *allowed)) == []


def test_the_runtime_imports_no_tool():
    assert _violations("sitl/runtime", lambda n: not _within(n, "tools", "bench")) == []


@pytest.mark.parametrize("folder", ["model", "sitl", "protocol", "tools"])
def test_every_first_party_import_resolves_to_a_module_of_the_tree(folder):
    # a rule that names a module that moved away would pass vacuously: every import must exist
    missing = []
    for path, module in _modules(folder):
        for name in _imports(path, module):
            if name.split(".")[0] in FIRST_PARTY:
                as_path = ROOT.joinpath(*name.split("."))
                if not (as_path.with_suffix(".py").exists() or (as_path / "__init__.py").exists()):
                    # ``from package import name``: the name may be a module or an attribute
                    parent = as_path.parent
                    if not ((parent.with_suffix(".py")).exists() or (parent / "__init__.py").exists()):
                        missing.append(f"{path.relative_to(ROOT)}: {name}")
    assert missing == []


def test_the_bridge_tool_runs_without_numpy():
    code = ("import sys\n"
            "from tools.bridge import parse_command\n"
            "for line in ('mask 0x41', 'state on', 'takeoff', 'geo 37.41 -6.0 3 0', 'ping 7', 'speed 1500'):\n"
            "    parse_command(line)\n"
            "loaded = sorted(m for m in ('numpy', 'scipy', 'model', 'sitl.core.vehicle') if m in sys.modules)\n"
            "print(loaded)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
