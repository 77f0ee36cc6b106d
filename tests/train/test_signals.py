"""Stop signals are answered at once: during start-up the run ends with 130 and leaves no directory;
while training a second signal ends it within seconds, keeping a checkpoint that resumes."""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

from opac2_jax.run.signals import exit_code
from tests.train._util import TOY, TOY_GROUP, run_train

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _start(out: pathlib.Path, *extra: str, env: dict | None = None) -> subprocess.Popen:
    cmd = [sys.executable, str(ROOT / "train.py"), "--algo", "td3", *TOY, "--checkpoint-every", "250",
           "--total-steps", "100000", *extra, "--out", str(out)]
    return subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT),
                                                **(env or {})},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(proc: subprocess.Popen, text: str) -> None:
    for line in proc.stdout:
        if text in line:
            return
    raise AssertionError(f"the run ended before printing {text!r}: {proc.stderr.read()[-2000:]}")


def test_a_signal_during_the_compile_ends_the_start_up(tmp_path):
    out = tmp_path / "run"
    # An empty compilation cache: the compile really runs (in XLA's threads) when the signal comes.
    proc = _start(out, env={"JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache")})
    _wait_for(proc, "compiling the chunk")
    t = time.time()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == exit_code(signal.SIGINT) == 130, err
    assert time.time() - t < 20
    assert "SIGINT during start-up" in err and "no checkpoint to write" in err and f"{out} removed" in err
    assert not out.exists()


@TOY_GROUP  # the resume below loads the toy TD3 programs that test_resume.py's runs compile
def test_a_second_signal_stops_at_once_keeping_a_resumable_checkpoint(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    _wait_for(proc, "step       500")
    proc.send_signal(signal.SIGTERM)
    time.sleep(0.2)
    t = time.time()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == exit_code(signal.SIGTERM) == 143, err
    assert time.time() - t < 10
    assert "SIGTERM received: finishing the current chunk" in err
    assert "second signal (SIGTERM): stopping now (exit 143); the last complete checkpoint is step" in err
    kept = int(err.split("the last complete checkpoint is step ")[1].split(";")[0].replace(",", ""))
    steps = sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    assert kept in steps  # a save the stop cut short stays a temporary directory, which no resume takes
    assert run_train("--resume", str(out), "--total-steps", str(steps[-1] + 250), "--no-progress") == 0
