"""Build and load the compiled kernel (``model/kernel/*.c``) on first use.

The sources are compiled once per version (the hash of the sources, the
generated layout header, the flags and the compiler) with the system C
compiler (``$CC``, default ``cc``) into ``$HERO_SITL_KERNEL_CACHE`` if set,
else ``$XDG_CACHE_HOME/hero-sitl`` (default ``~/.cache/hero-sitl``), atomically, so concurrent processes may
build it at once. Without a compiler :class:`KernelUnavailable` says what
failed and callers fall back to the Python implementation.

Flags: ``-O2`` without fast-math, ``-ffp-contract=off`` (no fused
multiply-add: each product is rounded as Python rounds it), and
``-fno-math-errno`` (sqrt inlined; it sets no errno Python would look at);
on an x86-64 machine whose processor has AVX2 (Linux's ``/proc/cpuinfo`` says
so) also ``-mavx2``: four doubles to a vector register (``hero_vd`` of
``physics.h``) and three-operand instructions, a sixth fewer instructions per
step; element-wise IEEE arithmetic either way, so the results are the same
bits. The flags are part of the version, so a cache shared with a machine
without AVX2 holds a kernel for each.

Layouts: a kernel object's state is a flat float64 array whose slots are
named in Python, in a module ``model/kernel/<name>_layout.py`` that calls
:func:`register_layout`; the build imports every such module and writes the
slots as ``#define`` lines into ``layout.h``, so C and Python read one
definition.
``HERO_SITL_KERNEL=python`` in the environment forces the Python path, and
``HERO_SITL_KERNEL_ISA=baseline`` the compiler's default target (no ``-mavx2``).
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib
import logging
import math
import os
import platform
import subprocess
import tempfile
import threading
from pathlib import Path

__all__ = ["KernelUnavailable", "load_library", "register_layout", "register_constant", "kernel_enabled",
           "cache_folder", "FLAGS"]

log = logging.getLogger(__name__)


def _isa_flags() -> tuple[str, ...]:
    """``("-mavx2",)`` on an x86-64 machine whose processor has AVX2 (read from Linux's
    ``/proc/cpuinfo``), else ``()`` (the compiler's default x86-64 or other target);
    ``()`` too when ``HERO_SITL_KERNEL_ISA=baseline`` asks for the default target (a kernel
    for any machine of the architecture; a test checks that both builds fly the same bits)."""
    if os.environ.get("HERO_SITL_KERNEL_ISA", "").strip().lower() == "baseline":
        return ()
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return ()
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        return ()
    return ("-mavx2",) if "avx2" in flags else ()


FLAGS = ("-O2", "-std=gnu11", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off", "-fno-math-errno",
         *_isa_flags())
_HERE = Path(__file__).resolve().parent
_LAYOUTS: dict[str, tuple[str, ...]] = {}
_CONSTANTS: dict[str, int | float] = {}
_LOCK = threading.Lock()
_LIBRARY: ctypes.CDLL | None = None
_FAILURE: KernelUnavailable | None = None  # why the build failed, once: not retried in this process


class KernelUnavailable(RuntimeError):
    """The compiled kernel cannot be built or loaded here; the message says why."""


def kernel_enabled() -> bool:
    """False when ``HERO_SITL_KERNEL=python`` asks for the Python implementation."""
    return os.environ.get("HERO_SITL_KERNEL", "").strip().lower() != "python"


def register_layout(prefix: str, fields: tuple[str, ...]) -> dict[str, int]:
    """Name the slots of a flat float64 state: ``PREFIX_FIELD`` -> index, and ``PREFIX_COUNT``.

    Called at import time by the ``*_layout.py`` module that owns the layout.
    Returns ``{field: index}`` for the Python side.
    """
    if _LIBRARY is not None and _LAYOUTS.get(prefix) != fields:
        raise RuntimeError(f"layout {prefix} registered after the kernel was loaded")
    if len(set(fields)) != len(fields):
        raise ValueError(f"layout {prefix} names a slot twice")
    _LAYOUTS[prefix] = tuple(fields)
    return {name: k for k, name in enumerate(fields)}


def register_constant(name: str, value: int | float) -> int | float:
    """A constant the C reads as ``#define NAME value`` (defined once, in Python); returns it. An int
    is written as such, a float as its exact hexadecimal literal (the very double)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"constant {name} is not a finite int or float: {value!r}")
    if name in _CONSTANTS and (type(_CONSTANTS[name]), _CONSTANTS[name]) != (type(value), value):
        raise ValueError(f"constant {name} registered twice with different values")
    _CONSTANTS[name] = value
    return value


def _literal(value: int | float) -> str:
    return str(value) if isinstance(value, int) else f"({value.hex()})"


def _header() -> str:
    lines = ["/* generated by model/kernel/build.py from the Python layouts: do not edit */",
             "#pragma once"]
    lines += [f"#define {name} {_literal(value)}" for name, value in sorted(_CONSTANTS.items())]
    for prefix in sorted(_LAYOUTS):
        fields = _LAYOUTS[prefix]
        lines += [f"#define {prefix}_{name} {k}" for k, name in enumerate(fields)]
        lines.append(f"#define {prefix}_COUNT {len(fields)}")
    return "\n".join(lines) + "\n"


def _sources() -> list[Path]:
    return sorted(_HERE.glob("*.c"))


def load_library() -> ctypes.CDLL:
    """The compiled kernel, built on first use and cached (see the module docstring).

    Raises :class:`KernelUnavailable` when there is no compiler, the build
    fails, or ``HERO_SITL_KERNEL=python`` is set.
    """
    global _LIBRARY, _FAILURE
    if not kernel_enabled():
        raise KernelUnavailable("HERO_SITL_KERNEL=python: the Python implementation is asked for")
    with _LOCK:
        if _LIBRARY is not None:
            return _LIBRARY
        if _FAILURE is not None:
            raise _FAILURE
        try:
            _LIBRARY = _load()
        except KernelUnavailable as exc:
            _FAILURE = exc
            log.warning("the compiled kernel is not available, the Python implementation flies: %s", exc)
            raise
        return _LIBRARY


def _load() -> ctypes.CDLL:
    """Build (unless cached) and load the library."""
    for module in sorted(_HERE.glob("*_layout.py")):
        importlib.import_module(f"model.kernel.{module.stem}")
    header = _header()
    sources = {p.name: p.read_text(encoding="utf-8") for p in _sources()}
    headers = {p.name: p.read_text(encoding="utf-8") for p in sorted(_HERE.glob("*.h")) if p.name != "layout.h"}
    cc = os.environ.get("CC", "cc")
    digest = hashlib.sha256(repr((header, sorted(sources.items()), sorted(headers.items()), FLAGS, cc))
                            .encode()).hexdigest()[:16]
    cache = cache_folder()
    lib = cache / f"kernel-{digest}.so"
    if not lib.exists():
        _compile(cc, cache, lib, header, sources, headers)
    try:
        return ctypes.CDLL(str(lib))
    except OSError as exc:
        raise KernelUnavailable(f"loading the compiled kernel {lib} failed: {exc}") from None


def cache_folder() -> Path:
    """Where built kernels are kept (see the module docstring)."""
    explicit = os.environ.get("HERO_SITL_KERNEL_CACHE")
    if explicit:
        return Path(explicit)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hero-sitl"


def _compile(cc: str, cache: Path, lib: Path, header: str, sources: dict[str, str],
             headers: dict[str, str]) -> None:
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise KernelUnavailable(f"cannot create the kernel cache {cache}: {exc.strerror}") from None
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        folder = Path(tmp)
        (folder / "layout.h").write_text(header, encoding="utf-8")
        for name, text in {**headers, **sources}.items():
            (folder / name).write_text(text, encoding="utf-8")
        out = folder / "kernel.so"
        command = [cc, *FLAGS, "-I", str(folder), "-o", str(out), *[str(folder / n) for n in sources], "-lm"]
        try:
            done = subprocess.run(command, capture_output=True, text=True)
        except OSError as exc:
            raise KernelUnavailable(f"the compiled kernel needs a C compiler ({cc}): {exc.strerror}") from None
        if done.returncode != 0:
            raise KernelUnavailable(f"compiling the kernel with {cc} failed: {done.stderr.strip()[:800]}")
        os.replace(out, lib)  # atomic: concurrent processes may build it at once
