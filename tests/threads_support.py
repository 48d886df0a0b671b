"""Which threads of a running process would take SIGINT or SIGTERM (read from ``/proc``).

The kernel hands a signal sent to a process to any one of its threads that does not block it;
Python runs the handler in the main thread only when that thread next runs, so a main thread
asleep would stop late had another thread taken the signal. Every thread but the main one,
ours and the Rerun SDK's, must block both.
"""

from __future__ import annotations

import os
from pathlib import Path

from sitl.runtime.stop_signals import STOP_SIGNALS

__all__ = ["STOP_SIGNALS", "threads", "stop_signal_takers"]


def threads(pid: int) -> dict[int, tuple[str, int]]:
    """The process's threads: id -> (name, blocked-signal mask, ``SigBlk``)."""
    found = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
        except FileNotFoundError:  # the thread ended while listed
            continue
        mask = next(int(line.split()[1], 16) for line in status.splitlines() if line.startswith("SigBlk:"))
        found[int(tid)] = (name, mask)
    return found


def stop_signal_takers(pid: int) -> list[str]:
    """The threads other than the main one that would take SIGINT or SIGTERM: "name (id)"."""
    return [f"{name} ({tid})" for tid, (name, mask) in threads(pid).items()
            if tid != pid and any(not mask & (1 << (s - 1)) for s in STOP_SIGNALS)]
