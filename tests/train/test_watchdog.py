"""A run that has not finished its first chunk in time names what it waits on and exits 4 (no silent hang)."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

from opac2_jax.run.watchdog import EXIT_CODE
from tests.train._util import TOY

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_stalled_start_exits_with_its_phase(tmp_path):
    # A fresh process: the watchdog ends the whole process, and 0.2 s passes long before any chunk.
    res = subprocess.run([sys.executable, str(ROOT / "train.py"), "--algo", "sac", *TOY, "--total-steps", "500",
                          "--first-chunk-timeout", "0.2", "--out", str(tmp_path / "run")],
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == EXIT_CODE, res.stderr[-2000:]
    assert "no chunk finished within 0.2 s; the run is waiting on " in res.stderr
    assert "--first-chunk-timeout sets the limit" in res.stderr
    assert "Thread" in res.stderr  # the Python stacks of the waiting threads
    assert not (tmp_path / "run" / "members").exists()
