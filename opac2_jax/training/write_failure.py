"""A write into the run folder that failed (a full disk, a read-only or vanished folder): one line
and exit code 5 from train.py, naming what failed, where, at which step, the last complete
checkpoint and the resume command. Tracebacks (orbax's background ones included) only with
OPAC2_JAX_DEBUG=1. Needs neither JAX nor MuJoCo. It lives in the training layer, where the
checkpointer raises it; the run folder's writers above raise it too (`opac2_jax.run.write_failure`
is its old name).
"""

from __future__ import annotations

import errno
import os
import pathlib
import re
from typing import Optional

EXIT_CODE = 5
DEBUG_ENV = "OPAC2_JAX_DEBUG"
# tensorstore (under orbax) reports an OS error inside a ValueError's text
_OS_ERROR_CODE = re.compile(r"os_error_code='?(\d+)")


def debug() -> bool:
    """OPAC2_JAX_DEBUG=1: show the tracebacks behind a one-line error."""
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


def error_number(exc: BaseException) -> Optional[int]:
    """The errno behind `exc`: an OSError's own, or the code in an orbax/tensorstore error's text."""
    if isinstance(exc, OSError) and exc.errno:
        return exc.errno
    found = _OS_ERROR_CODE.search(str(exc))
    return int(found.group(1)) if found else None


def reason(exc: BaseException) -> str:
    """`exc` in a few words: '[Errno 28] No space left on device' where an errno is known."""
    number = error_number(exc)
    if number is not None:
        return f"[Errno {number}] {os.strerror(number)}"
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}".rstrip(": ")


class WriteFailed(RuntimeError):
    """Writing `what` to `path` failed; `advise` adds what is left to resume from."""

    def __init__(self, what: str, path: pathlib.Path | str, error: BaseException, step: Optional[int] = None):
        self.what, self.path, self.error, self.step = what, pathlib.Path(path), error, step
        self.advice = ""
        super().__init__(what)

    def __str__(self) -> str:
        at = f" at step {self.step:,}" if self.step is not None else ""
        return f"writing {self.what}{at} failed: {reason(self.error)} ({self.path}){self.advice}"

    def advise(self, run_dir: pathlib.Path, last_checkpoint: Optional[pathlib.Path]) -> None:
        """Name the last complete checkpoint of `run_dir` (None: there is none) and how to go on from it."""
        number = error_number(self.error)
        if not run_dir.is_dir():
            self.advice = f"; {run_dir} no longer exists, so nothing is left to resume"
            return
        if last_checkpoint is None:
            self.advice = "; no checkpoint was written, so the run cannot resume: start it again with --overwrite"
            return
        when = {errno.ENOSPC: "once space is freed", errno.EDQUOT: "once space is freed",
                errno.EROFS: "once the folder is writable again",
                errno.EACCES: "once the folder is writable again"}.get(number, "once the cause is fixed")
        self.advice = (f"; the last complete checkpoint is step {int(last_checkpoint.name):,} ({last_checkpoint}); "
                       f"{when}, resume with: python train.py --resume {run_dir}")
