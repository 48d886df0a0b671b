"""``sitl`` (and ``python -m sitl``): the simulator's command line, :mod:`sitl.runtime.cli`.

This entry keeps a stop signal that arrives during the start-up's imports
(:mod:`sitl.runtime.stop_signals`) before it imports the command line, so
Ctrl+C or SIGTERM at any moment stops ``sitl`` cleanly.
"""

from __future__ import annotations

import sys

from sitl.runtime.stop_signals import keep_stop_signals


def main() -> int:
    """Run ``sitl`` on ``sys.argv``; its exit status."""
    keep_stop_signals()
    from sitl.runtime.cli import main as cli_main

    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
