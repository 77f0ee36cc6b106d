"""One writer per run folder: a second train.py is refused in seconds, before JAX, naming the holder;
a lock a dead process left is taken over; the owner record decides where the OS lock cannot."""

from __future__ import annotations

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from opac2_jax.run import checks, lock, preflight
from opac2_jax.run.flags import ConfigError, TrainConfig, config_to_json
from tests.train._util import ROOT, TOY, TOY_GROUP, python, refused, run_train


def _holder(run_dir: pathlib.Path, process: int = 0) -> subprocess.Popen:
    """A live process holding the lock of `run_dir` (jax.distributed process `process`'s) until killed."""
    proc = python("import pathlib, sys, time\nfrom opac2_jax.run import lock\n"
                  "lock.claim(pathlib.Path(sys.argv[1]), int(sys.argv[2]))\nprint('held', flush=True)\n"
                  "time.sleep(600)\n", str(run_dir), str(process))
    assert proc.stdout.readline().strip() == "held", proc.stderr.read()
    return proc


def _saved_run(run_dir: pathlib.Path) -> None:
    """A config.json as train.py writes it, without any checkpoint."""
    run_dir.mkdir(parents=True)
    flags = config_to_json(TrainConfig(algo="td3", env="ToyPointGoal"))
    member = {"index": 0, "seed": 0, "label": "seed=0", "overrides": {}, "hparams": {}}
    (run_dir / "config.json").write_text(json.dumps({"train_config": flags, "algo": "td3", "env": "ToyPointGoal",
                                                     "members": [member]}))


# ---------------------------------------------------------------------------------- the lock itself
def test_a_second_claim_is_refused_naming_the_holder(tmp_path):
    held = lock.claim(tmp_path)
    with pytest.raises(lock.Busy) as refused:
        lock.claim(tmp_path)
    text = str(refused.value)
    assert f"pid {os.getpid()} on {socket.gethostname()}, since " in text and str(tmp_path) in text
    assert lock.holder(tmp_path) == held.owner
    held.release()
    assert not (tmp_path / lock.LOCK).exists() and lock.holder(tmp_path) is None
    lock.claim(tmp_path).release()  # free again


def test_a_dead_processs_lock_is_taken_over(tmp_path, capsys):
    dead = python("import os, pathlib, sys\nfrom opac2_jax.run import lock\n"
                  "lock.claim(pathlib.Path(sys.argv[1]))\nos._exit(0)\n", str(tmp_path))
    assert dead.wait(timeout=60) == 0, dead.stderr.read()
    left = lock.read_owner(tmp_path / lock.LOCK)
    assert left is not None and left.pid == dead.pid  # its record stays; its OS lock went with it
    assert lock.holder(tmp_path) is None
    held = lock.claim(tmp_path)
    assert held.owner.pid == os.getpid()
    assert f"its holder (pid {dead.pid} on" in capsys.readouterr().err
    held.release()


def test_without_os_locks_the_owner_record_decides(tmp_path, monkeypatch):
    """As on NFS mounted with nolock: flock cannot see the holder, its record does."""
    monkeypatch.setattr(lock, "_os_lock", lambda fd: False)
    proc = _holder(tmp_path)
    try:
        with pytest.raises(lock.Busy, match=f"pid {proc.pid} on"):
            lock.claim(tmp_path)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    lock.claim(tmp_path).release()  # the pid no longer runs: taken over


def _foreign(path: pathlib.Path, alive: float) -> lock.Owner:
    owner = lock.Owner("another-host", 4242, alive - 60, alive, boot="other-boot", start=1)
    path.write_text(owner.text() + "\n")
    return owner


def test_another_hosts_record_is_live_while_its_heartbeat_moves(tmp_path, monkeypatch):
    monkeypatch.setattr(lock, "_os_lock", lambda fd: False)
    monkeypatch.setattr(lock, "STALE_S", 1.5)
    path = tmp_path / lock.LOCK
    _foreign(path, time.time())
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(0.3):
            _foreign(path, time.time())

    beating = threading.Thread(target=beat)
    beating.start()
    try:
        with pytest.raises(lock.Busy, match="pid 4242 on another-host"):
            lock.claim(tmp_path)
    finally:
        stop.set()
        beating.join()
    t = time.monotonic()
    held = lock.claim(tmp_path)  # the heartbeat stands still now: stale after STALE_S
    assert 1.4 < time.monotonic() - t < 10 and held.owner.host == socket.gethostname()
    held.release()


def test_a_program_locks_its_folder_and_each_tasks(tmp_path):
    program = tmp_path / "prog"
    claim = preflight.claim(TrainConfig(algo="sac", env="PointGoal2,CarGoal2", out=program))
    for folder in (program, program / "PointGoal2", program / "CarGoal2"):
        assert lock.holder(folder) is not None, folder
    with pytest.raises(ConfigError, match="being written by another run"):
        preflight.claim(TrainConfig(algo="sac", env="PointGoal2", out=program / "PointGoal2", overwrite=True))
    claim.refused()  # a refused fresh program takes its folders with it
    assert not program.exists()


def test_each_distributed_process_locks_its_own_file(tmp_path, monkeypatch):
    """Every process of a jax.distributed run locks the folder under its index, known before JAX
    from the launcher's variables (JAX's own, SLURM's) or, failing those, once JAX has joined."""
    from opac2_jax.training.distributed import ENV_VARS, process_index_from_env

    for name in (*ENV_VARS, "SLURM_JOB_ID", "SLURM_NTASKS", "SLURM_PROCID"):
        monkeypatch.delenv(name, raising=False)
    assert process_index_from_env("off") == process_index_from_env("auto") == 0
    assert process_index_from_env("on") is None  # only JAX's cluster detection can tell
    monkeypatch.setenv("SLURM_JOB_ID", "7")
    monkeypatch.setenv("SLURM_NTASKS", "2")
    monkeypatch.setenv("SLURM_PROCID", "1")
    assert process_index_from_env("auto") == 1
    claim = preflight.claim(TrainConfig(algo="sac", env="PointGoal2", out=tmp_path / "run"))
    assert [held.path.name for held in claim.held] == ["writer.process1.lock"]
    assert lock.holder(tmp_path / "run", process=1) is not None and lock.holder(tmp_path / "run") is None
    claim.release()


def test_a_resume_is_refused_only_by_a_lock_of_its_own_process_index(tmp_path, monkeypatch):
    """The processes of one jax.distributed resume start together: process 0's lock, taken a moment
    before process 1 checks the folder, is a peer's and must not refuse process 1; a lock of process
    1's own index is a second launch's."""
    run = tmp_path / "run"
    _saved_run(run)
    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "127.0.0.1:1")
    monkeypatch.setenv("JAX_NUM_PROCESSES", "2")
    for held_by in (0, 1):
        proc = _holder(run, held_by)
        try:
            for me in (0, 1):
                monkeypatch.setenv("JAX_PROCESS_ID", str(me))
                if me == held_by:
                    with pytest.raises(ConfigError, match=f"being written by another run \\(pid {proc.pid} on"):
                        checks.command_line(TrainConfig(resume=run))
                else:
                    assert checks.command_line(TrainConfig(resume=run)).resume == run
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()


# ---------------------------------------------------------------------------------- train.py refuses early
def test_refusals_of_the_folder_and_the_flags_come_before_jax(tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    (full / "notes.txt").write_text("mine")
    msg, took = refused("--algo", "td3", *TOY, "--out", str(full))
    assert "already holds files" in msg and took < 15

    saved = tmp_path / "saved"
    _saved_run(saved)
    msg, took = refused("--resume", str(saved))
    assert "no complete checkpoint" in msg and took < 15

    msg, took = refused("--algo", "td3", *TOY, "--num-envs", "0", "--out", str(tmp_path / "new"))
    assert "--num-envs" in msg and took < 15
    assert not (tmp_path / "new").exists()

    busy = tmp_path / "busy"
    _saved_run(busy)
    proc = _holder(busy)
    try:
        for args in (["--algo", "td3", *TOY, "--overwrite", "--out", str(busy)], ["--resume", str(busy)]):
            msg, took = refused(*args)
            assert f"being written by another run (pid {proc.pid} on {socket.gethostname()}, since " in msg
            assert took < 15
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert (busy / "config.json").exists()  # the refused --overwrite removed nothing


@TOY_GROUP
def test_a_second_train_py_is_refused_while_the_first_trains(tmp_path, capsys):
    out = tmp_path / "run"
    first = subprocess.Popen([sys.executable, str(ROOT / "train.py"), "--algo", "td3", *TOY, "--checkpoint-every",
                              "250", "--total-steps", "100000", "--out", str(out)], cwd=ROOT, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)},
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 600
        while not list((out / "checkpoints").glob("*/sizes.json")):  # a complete checkpoint: resumable
            assert first.poll() is None, first.stderr.read()
            assert time.monotonic() < deadline
            time.sleep(0.2)
        for args in (["--algo", "td3", *TOY, "--out", str(out)],
                     ["--algo", "td3", *TOY, "--overwrite", "--out", str(out)],
                     ["--resume", str(out)]):
            msg, took = refused(*args)
            assert f"(pid {first.pid} on " in msg and took < 15, msg
        assert first.poll() is None  # still training
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    last = max(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    capsys.readouterr()
    assert run_train("--resume", str(out), "--total-steps", str(last + 250), "--no-progress") == 0
    assert f"its holder (pid {first.pid} on" in capsys.readouterr().err  # killed: its lock taken over
    assert not (out / lock.LOCK).exists()  # released at the end
