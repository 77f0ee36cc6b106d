"""Stop signals (SIGINT, SIGTERM), answered at once whatever the main thread is blocked in.

The main thread of a run can sit for minutes in native code (an XLA compile, a device call) where
no Python signal handler runs. So the handlers only wake a watcher thread (`signal.set_wakeup_fd`),
which answers in one line on stderr:

- during start-up (before the training loop): nothing has been trained, so there is nothing to
  checkpoint; the run directory a fresh run created is removed (a resumed run's is left as it was,
  still resumable) and the process ends with 128 + the signal number (130 for Ctrl-C, 143 for
  SIGTERM), as shells report a process a signal ended;
- while training: the first signal asks the loop to stop after the current chunk, checkpoint and
  exit 0; a second one ends the process at once with 128 + the signal number. The last complete
  checkpoint stays: orbax writes each step into a temporary directory and renames it when
  complete, and a resume never takes a temporary one.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import Callable, Optional

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_code(signum: int) -> int:
    """The exit status of a process that a signal stopped: 128 + its number (SIGINT: 130)."""
    return 128 + signum


class StopSignals:
    """Owns SIGINT/SIGTERM for one run, from `__init__` until `close`; `requested` tells the
    training loop to stop after the current chunk."""

    def __init__(self) -> None:
        self.requested = False
        self._training = False
        self._checkpoints = True
        self._last_checkpoint: Optional[int] = None
        self._resume_hint = ""
        self._cleanup: Optional[Callable[[], str]] = None
        self._seen = 0
        self._lock = threading.Lock()
        self._installed = threading.current_thread() is threading.main_thread()
        if not self._installed:  # signal handlers belong to the main thread
            return
        self._read, self._write = os.pipe()
        os.set_blocking(self._write, False)
        self._previous = {sig: signal.signal(sig, lambda signum, frame: None) for sig in SIGNALS}
        self._previous_fd = signal.set_wakeup_fd(self._write, warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._watch, name="opac2-stop-signals", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ what the runner tells it
    def on_startup_stop(self, cleanup: Callable[[], str]) -> None:
        """`cleanup` runs if a signal ends the start-up; it returns what it did, for the message."""
        self._cleanup = cleanup

    def training(self, checkpoints: bool, last_checkpoint: Optional[int], resume_hint: str) -> None:
        """The training loop starts: from now on a first signal stops after the current chunk."""
        with self._lock:
            self._training, self._checkpoints = True, checkpoints
            self._last_checkpoint, self._resume_hint = last_checkpoint, resume_hint

    def checkpointed(self, step: int) -> None:
        """A checkpoint of `step` is complete on disk."""
        self._last_checkpoint = step

    def close(self) -> None:
        """Give the process its previous handlers back (matters when a run is called in-process)."""
        if not self._installed:
            return
        self._installed = False
        signal.set_wakeup_fd(self._previous_fd)
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        os.write(self._write, b"\0")  # wakes the watcher, which then ends
        self._thread.join(timeout=5)
        os.close(self._write)
        os.close(self._read)

    # ------------------------------------------------------------------ the watcher thread
    def _watch(self) -> None:
        while True:
            for signum in os.read(self._read, 64):
                if signum == 0:
                    return
                if signum in SIGNALS:
                    self._answer(signal.Signals(signum))

    def _answer(self, sig: signal.Signals) -> None:
        with self._lock:
            self._seen += 1
            code = exit_code(sig.value)
            if not self._training:
                done = self._cleanup() if self._cleanup else ""
                self._exit(f"{sig.name} during start-up: nothing has been trained yet, so there is no "
                           f"checkpoint to write; stopping now (exit {code}){done}.", code)
            elif self._seen == 1:
                self.requested = True
                then = "checkpointing and exiting 0" if self._checkpoints else "exiting 0 (checkpoints are off)"
                _say(f"{sig.name} received: finishing the current chunk, then {then}. "
                     "A second signal stops at once, keeping the last complete checkpoint.")
            else:
                kept = (f"the last complete checkpoint is step {self._last_checkpoint:,}; {self._resume_hint}"
                        if self._last_checkpoint is not None else "no checkpoint had been written")
                self._exit(f"second signal ({sig.name}): stopping now (exit {code}); {kept}", code)

    @staticmethod
    def _exit(message: str, code: int) -> None:
        """End the whole process now: the main thread may not return to Python for minutes."""
        _say(message)
        try:
            sys.stdout.flush()
        finally:
            os._exit(code)


def _say(message: str) -> None:
    print(f"\n[opac2-jax] {message}", file=sys.stderr, flush=True)
