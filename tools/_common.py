"""Helpers the design tools share: the design configuration, gain files, output files, a progress bar."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from sitl.runtime.argtypes import finite, positive

__all__ = ["add_design_args", "design_config", "load_gains", "ProgressBar", "finite", "positive",
           "output_path", "write_whole"]


def add_design_args(parser: argparse.ArgumentParser) -> None:
    """--config and --period: where the design model and its period come from."""
    g = parser.add_argument_group("design model")
    g.add_argument("--config", metavar="FILE", help="TOML configuration: its [model], [control] and "
                   "[dsp] period_ms (default: the built-in defaults; see sitl --print-config)")
    g.add_argument("--period", type=int, metavar="MS", help="control period in ms (default: the configuration's, 50)")


def design_config(args: argparse.Namespace):
    """The configuration the design tools work with (ConfigError on a bad file)."""
    from sitl.runtime.config import load_config

    config = load_config(args.config)
    if args.period is not None:
        config = config.override("dsp", period_ms=args.period)
    return config


def load_gains(path: str, *, verify: bool = True):
    """A gain-table file, or UserError saying why it cannot be used."""
    from model.kappa_file import KappaFileError, load_kappa_file
    from sitl.runtime.participant import UserError

    try:
        return load_kappa_file(path, verify=verify)
    except KappaFileError as exc:
        raise UserError(str(exc)) from None


def output_path(path: str, what: str) -> Path:
    """``path`` as a file we can write: its folder must exist and it must not be a folder."""
    from sitl.runtime.participant import UserError

    p = Path(path)
    if p.is_dir():
        raise UserError(f"{what} {path!r} is a directory; give a file name")
    if not p.parent.exists():
        raise UserError(f"{what} {path!r}: folder {str(p.parent)!r} does not exist")
    return p


def write_whole(path: Path, content: str | Callable[[TextIO], None], encoding: str = "utf-8") -> None:
    """Write the text file ``path`` whole or not at all: ``content`` (a string, or a function writing
    to the open file) goes to a temporary file beside it, renamed over ``path`` once complete. An
    OSError names ``path``, not the temporary file."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w", encoding=encoding, newline="\n") as fh:
            if callable(content):
                content(fh)
            else:
                fh.write(content)
        tmp.replace(path)
    except OSError as exc:
        with contextlib.suppress(OSError):  # (a folder that refused the file may refuse this too)
            tmp.unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror, str(path)) from None


class ProgressBar:
    """``progress(done, total)`` drawing a bar on standard error -- only when it is a terminal."""

    def __init__(self, label: str, stream=None, width: int = 30) -> None:
        self.stream = stream or sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label, self.width = label, width
        self._t0 = time.perf_counter()
        self._last = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        filled = int(self.width * done / total)
        if filled == self._last and done < total:
            return
        self._last = filled
        bar = "#" * filled + "." * (self.width - filled)
        self.stream.write(f"\r{self.label} [{bar}] {done}/{total} {time.perf_counter() - self._t0:5.2f} s")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()
