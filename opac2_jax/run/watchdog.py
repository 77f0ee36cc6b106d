"""A deadline on the start of a run: a run that hangs before its first chunk says where, and exits.

A stalled device program (a deadlocked collective or thread pool) blocks the main thread inside
XLA, where no Python exception can reach it. So a daemon thread waits on the deadline instead,
prints the phase the run is in plus every thread's Python stack on stderr, and ends the process.
Nothing runs inside the jitted programs.
"""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
import time

EXIT_CODE = 4


class Watchdog:
    """Ends the process with EXIT_CODE if `finish` is not called within `timeout_s` (0: never)."""

    def __init__(self, timeout_s: float, flag: str = "--first-chunk-timeout"):
        self.timeout_s = timeout_s
        self.flag = flag
        self.phase = "starting"
        self._since = time.monotonic()
        self._done = threading.Event()
        if timeout_s > 0:
            threading.Thread(target=self._watch, name="opac2-watchdog", daemon=True).start()

    def enter(self, phase: str) -> None:
        """Name what the run waits for next (shown if the deadline passes during it)."""
        self.phase, self._since = phase, time.monotonic()

    def finish(self) -> None:
        self._done.set()

    def _watch(self) -> None:
        if self._done.wait(self.timeout_s):
            return
        waited = time.monotonic() - self._since
        sys.stderr.write(f"\n[opac2-jax] error: no chunk finished within {self.timeout_s:g} s; the run is waiting on "
                         f"{self.phase} (for {waited:.0f} s). Stacks of every thread follow; {self.flag} sets the "
                         "limit (0 turns it off).\n")
        sys.stderr.flush()
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(EXIT_CODE)
