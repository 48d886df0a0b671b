"""``sitl-tools``: design and analysis tools, one subcommand each.

Every subcommand is a module with ``add_arguments(parser)`` and
``run(args) -> int``, listed in :data:`SUBCOMMANDS` and imported only when
chosen. A user's mistake (bad argument, missing or malformed file, a path
that cannot be written, a request the DSP refuses) is one line on standard
error and exit status 2 -- never a traceback; running out of memory is one
line and exit status 1; a reader that closes our output early (``| head``)
ends the subcommand quietly with status 0. Help texts are the modules'
docstrings with their reST markup turned into plain text.

SIGINT and SIGTERM interrupt the subcommand: a flight running under
:func:`stopped_by_signals` is asked to stop and ends at its next safe point
(its participants close as after any stop, so a recording is finished with
its footer and loses nothing); anything else is interrupted where it is, the
interrupt unwinding through it. Either way one line says so, and the exit
status is 128 + the signal's number (130, 143), as a shell reports it. A
second signal while a flight is stopping interrupts at once.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: see README

import argparse
import contextlib
import importlib
import re
import signal
import sys
from typing import Callable

from sitl.runtime.stop_signals import STOP_SIGNALS

__all__ = ["main", "SUBCOMMANDS", "Interrupted", "plain_text", "stopped_by_signals"]


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signal.Signals(signum).name}")
        self.signum = signum


_stoppers: list[Callable[[str], None]] = []
"""The stop methods of the runs now under :func:`stopped_by_signals` (innermost last)."""
_caught: list[int] = []
"""The signal that asked them to stop, if one did."""


def _interrupt(signum, _frame):
    if _stoppers and not _caught:
        _caught.append(signum)
        _stoppers[-1](f"signal {signal.Signals(signum).name}")
        return
    raise Interrupted(signum)


@contextlib.contextmanager
def stopped_by_signals(stop: Callable[[str], None]):
    """While inside, SIGINT and SIGTERM call ``stop(reason)`` (``reason``: "signal SIGTERM") instead
    of interrupting wherever the main thread is; on leaving, :class:`Interrupted` is raised if one
    did. Only where ``sitl-tools`` handles the signals: elsewhere it changes nothing."""
    _stoppers.append(stop)
    try:
        yield
    finally:
        _stoppers.remove(stop)
    if _caught and not _stoppers:
        raise Interrupted(_caught.pop())


_ROLE = re.compile(r":[a-z]+:`~?([^`<]*?)(?:\s*<[^>]*>)?`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain_text(text: str | None) -> str | None:
    """reST as a person reads it in a terminal: ``:class:`~a.b.C``` -> ``C``, ````x```` -> ``x``."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1] if "~" in m.group(0) else m.group(1), text)
    return _LITERAL.sub(r"\1", text)

SUBCOMMANDS = {
    "fly": ("tools.fly", "fly a closed-loop pattern offline and report the tracking (control.m)"),
    "linearize": ("tools.linearize", "the hover point, A, B, C, D at a yaw, eigenvalues, controllability (lin0/lin)"),
    "gains": ("tools.gains", "the kappa(yaw) gain table, checked, for --kappa-file (gnrKij)"),
    "header": ("tools.header", "a self-contained C header with the gain table and kappa() (gnrKis)"),
    "validate-linear": ("tools.validate_linear",
                        "linear vs nonlinear responses to small input perturbations (sim_discreto.mdl)"),
    "experiment": ("tools.experiment", "fly one of the identification experiments of section 4.4.2 and log it"),
    "identify": ("tools.identify", "estimate the model parameters from experiment logs by least squares"),
    "plot": ("tools.plot", "PNG figures and a GIF animation of a recorded flight (intLog.m)"),
    "import-log": ("tools.import_log", "turn a Status Module CSV log into an .rrd recording"),
    "bridge": ("tools.bridge", "a Bridge Module client for the DSP serial link: send commands, print frames"),
    "campaign": ("tools.campaign", "Monte-Carlo campaign of fly runs over drawn parameters: Parquet, summary, plots"),
}
"""Subcommand -> (module, one-line help)."""


def main(argv: list[str] | None = None) -> int:
    """Run ``sitl-tools`` on ``argv`` (default: ``sys.argv[1:]``); its exit status. SIGINT and SIGTERM
    are handled from the first line on: one during the imports or the parsing stops it as well."""
    _caught.clear()
    previous = {s: signal.signal(s, _interrupt) for s in STOP_SIGNALS}
    argv = sys.argv[1:] if argv is None else argv
    chosen = next((a for a in argv if not a.startswith("-")), None)
    command = f"sitl-tools {chosen}" if chosen in SUBCOMMANDS else "sitl-tools"  # what its lines begin with
    try:
        module, args = _parsed(argv, chosen)
        return _run(module, args, command)
    except Interrupted as exc:
        print(f"{command}: stopped by {exc}", file=sys.stderr)
        return 128 + exc.signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _parsed(argv: list[str], chosen: str | None):
    """The ``chosen`` subcommand's module (imported only now) and ``argv`` parsed (argparse exits on
    a usage error)."""
    parser = argparse.ArgumentParser(prog="sitl-tools", description="HERO SITL design and analysis tools.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            modules[name] = importlib.import_module(module_name)
            modules[name].add_arguments(p)
            p.description, p.epilog = plain_text(p.description), plain_text(p.epilog)
            for action in p._actions:
                action.help = plain_text(action.help)
    args = parser.parse_args(argv)
    return modules[args.command], args


def _run(module, args: argparse.Namespace, command: str) -> int:
    """``module.run(args)``'s status, a user's mistake or a failure said in one line beginning with ``command``."""
    from sitl.core.errors import DspError
    from sitl.runtime.config import ConfigError
    from sitl.runtime.participant import UserError

    try:
        return module.run(args)
    except (ConfigError, UserError, DspError) as exc:
        print(f"{command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output went away (``| head``): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        if exc.filename is None:
            raise
        print(f"{command}: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except MemoryError as exc:  # e.g. a flight log for an absurd --timeout: a failure, said in one line
        print(f"{command}: out of memory ({exc or 'allocation failed'})", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
