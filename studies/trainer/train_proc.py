"""A train.py process as the trainer studies start it, the run-folder records they read back, and
what they write beside their rows: the commit of the tree and the card. Shared by the smoke job,
the engine study and the env-start study."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time
from typing import Optional

ROOT = pathlib.Path(__file__).resolve().parents[2]


def read_json(path: pathlib.Path) -> Optional[dict]:
    """A JSON file's content, or None where it is missing or not (yet) whole."""
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def last_eval(run_dir: pathlib.Path) -> Optional[dict]:
    """Member 0's last whole evaluation record of a run folder (a torn last line is skipped), or None."""
    path = run_dir / "members" / "0" / "eval.jsonl"
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            return json.loads(line)
        except ValueError:
            continue
    return None


class Proc:
    """One train.py process of a row, its output in `<folder>.log`. Processes side by side share one
    card: each preallocates `gpu_share` of its memory (unless the environment says otherwise)."""

    def __init__(self, args: list[str], out: pathlib.Path, gpu_share: float = 0.18):
        self.out = out
        self.log = out.with_suffix(".log")
        self.args = [sys.executable, "train.py", *args, "--no-progress", "--out", str(out)]
        self.started = time.monotonic()
        with self.log.open("a") as log:
            log.write("$ " + " ".join(self.args[1:]) + "\n")
            log.flush()
            self.popen = subprocess.Popen(self.args, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                          env={"XLA_PYTHON_CLIENT_MEM_FRACTION": str(gpu_share), **os.environ,
                                               "PYTHONUNBUFFERED": "1"})
        self.wall: Optional[float] = None

    def poll(self) -> Optional[int]:
        rc = self.popen.poll()
        if rc is not None and self.wall is None:
            self.wall = time.monotonic() - self.started
        return rc

    def kill(self) -> None:
        if self.poll() is None:
            self.popen.send_signal(signal.SIGKILL)
            self.popen.wait()
            self.poll()

    def compiled(self) -> bool:
        return "compiled in" in self.log.read_text(errors="replace")


def this_commit() -> str:
    """The commit of this tree: a copied tree's `.commit` file (`git rev-parse HEAD > .commit` where it
    was copied from), else git's HEAD."""
    path = ROOT / ".commit"
    if path.exists():
        return path.read_text().strip()
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def card() -> str:
    """The first NVIDIA card's name, or \"no NVIDIA card\"."""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                             text=True, timeout=30).stdout.strip().splitlines()
        return out[0] if out else "no NVIDIA card"
    except (OSError, subprocess.SubprocessError):
        return "no NVIDIA card"
