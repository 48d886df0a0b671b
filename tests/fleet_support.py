"""Helpers of the fleet tests: a subprocess whose output lines are collected, free port blocks."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import threading
import time

T = 20.0
SITL = [sys.executable, "-m", "sitl.runtime.cli"]


class Process:
    """A subprocess whose output lines are collected by threads and waited on with a condition."""

    def __init__(self, args, stdin=subprocess.PIPE, env=None):
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1", **(env or {}))
        self.p = subprocess.Popen(args, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=env)
        self.lines = {"out": [], "err": []}
        self.cond = threading.Condition()
        self.threads = [threading.Thread(target=self._collect, args=(name, stream), daemon=True)
                        for name, stream in (("out", self.p.stdout), ("err", self.p.stderr))]
        for t in self.threads:
            t.start()

    def _collect(self, name, stream):
        for line in stream:
            with self.cond:
                self.lines[name].append(line.rstrip("\n"))
                self.cond.notify_all()
        with self.cond:
            self.lines[name].append(None)
            self.cond.notify_all()

    def wait_lines(self, name, pattern, count, timeout=T):
        """The first ``count`` lines of std``name`` matching ``pattern`` (AssertionError after ``timeout``)."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                found = [line for line in self.lines[name] if line is not None and regex.search(line)]
                if len(found) >= count:
                    return found[:count]
                left = deadline - time.monotonic()
                assert left > 0 and None not in self.lines[name], \
                    f"no {count} x {pattern!r} on std{name}: {self.lines}"
                self.cond.wait(left)

    def finish(self, timeout=T):
        rc = self.p.wait(timeout)
        for t in self.threads:
            t.join(timeout)
        return rc

    def kill(self):
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(T)


def free_udp_ports(count: int, start: int = 24540, attempts: int = 200) -> int:
    """A base port such that ``count`` consecutive UDP and TCP ports from it are free on 127.0.0.1."""
    for base in range(start, start + attempts * count, count):
        socks = []
        try:
            for port in range(base, base + count):
                for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    s = socket.socket(socket.AF_INET, kind)
                    socks.append(s)
                    s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {count} consecutive free ports from {start}")
