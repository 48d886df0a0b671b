"""``sitl-tools``: design and analysis tools, one subcommand each.

Every subcommand is a module with ``add_arguments(parser)`` and
``run(args) -> int``, listed in :data:`SUBCOMMANDS` and imported only when
chosen. A user's mistake (bad argument, missing or malformed file) is one
line on standard error and exit status 2.

SIGINT and SIGTERM interrupt the subcommand: the interrupt unwinds through
whatever it runs (a simulation closes its participants, so a recording is
finished with its footer), one line says so, and the exit status is
128 + the signal's number (130, 143), as a shell reports it.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: see README

import argparse
import importlib
import signal
import sys

__all__ = ["main", "SUBCOMMANDS", "Interrupted"]


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; ``signum`` says which."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signal.Signals(signum).name}")
        self.signum = signum


def _interrupt(signum, _frame):
    raise Interrupted(signum)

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
    from sitl.runtime.config import ConfigError
    from sitl.runtime.participant import UserError

    parser = argparse.ArgumentParser(prog="sitl-tools", description="HERO SITL design and analysis tools.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    argv = sys.argv[1:] if argv is None else argv
    chosen = next((a for a in argv if not a.startswith("-")), None)
    modules = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            modules[name] = importlib.import_module(module_name)
            modules[name].add_arguments(p)
    args = parser.parse_args(argv)
    previous = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return modules[args.command].run(args)
    except (ConfigError, UserError) as exc:
        print(f"sitl-tools {args.command}: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"sitl-tools {args.command}: stopped by {exc}", file=sys.stderr)
        return 128 + exc.signum
    except BrokenPipeError:  # the reader of our output went away (``| head``): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
