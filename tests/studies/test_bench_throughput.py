"""The throughput job of studies/launch/bench_gpu.sh without a GPU (THROUGHPUT_DRY=1): every command
it would run parses and passes train.py's checks, the arms are the ones its usage names, and
nothing is written."""

from __future__ import annotations

import os
import pathlib
import shlex
import subprocess
import sys

import train
from studies.trainer.update_profile import PRECISION_NAMES

ROOT = pathlib.Path(__file__).resolve().parents[2]
TASKS = ("PointGoal2", "PointButton2", "PointPush2")


def _dry_commands(out: pathlib.Path, **env: str) -> list[list[str]]:
    environ = {**os.environ, "OUT": str(out), "THROUGHPUT_DRY": "1", "JAX_PLATFORMS": "cpu", **env,
               "PATH": f"{pathlib.Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    proc = subprocess.run(["bash", "studies/launch/bench_gpu.sh", "throughput"], cwd=ROOT, env=environ,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "physics engine (impl=auto): jax on cpu" in proc.stdout  # which engine it would run, said first
    return [shlex.split(line[len("would run: "):]) for line in proc.stdout.splitlines()
            if line.startswith("would run: ")]


def _flag(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1]


def test_the_dry_job_names_every_arm_and_each_command_passes_the_checks(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    commands = _dry_commands(out)
    update, runs = commands[0], commands[1:]
    assert update[:3] == ["python3", "-m", "studies.trainer.update_profile"]
    assert _flag(update, "--members") == "5,10,20,40,80,160"
    assert _flag(update, "--precision").split(",") == ["highest", "tf32", "bf16"]
    assert set(_flag(update, "--precision").split(",")) <= set(PRECISION_NAMES)
    arms = []
    for argv in runs:
        assert argv[:2] == ["python3", "train.py"]
        cfg = train.check(argv[2:])  # the flags parse and pass train.py's checks, nothing built
        arms.append((pathlib.Path(_flag(argv, "--out")).parent.name, cfg.env, cfg.num_seeds, cfg.matmul_precision,
                     cfg.total_steps))
    packed = ",".join(TASKS)
    assert arms == [("packed_tf32", packed, 5, "tf32", 50_000)] + [("serial_tf32", t, 5, "tf32", 50_000) for t in TASKS] \
        + [("packed_highest", packed, 5, "highest", 50_000)] + [("serial_highest", t, 5, "highest", 50_000) for t in TASKS] \
        + [("restart_tf32", packed, 5, "tf32", 256)]  # one iteration of the first process, from the cache
    assert list(out.iterdir()) == []


def test_the_arms_and_sizes_follow_the_environment(tmp_path):
    commands = _dry_commands(tmp_path, UPDATE_MEMBERS="", THROUGHPUT_ARMS="serial_highest",
                             THROUGHPUT_ENVS="PointPush2", THROUGHPUT_STEPS="20000")
    assert [c[1] for c in commands] == ["train.py", "train.py"]  # no update part
    assert [(_flag(c, "--env"), _flag(c, "--total-steps")) for c in commands] == [("PointPush2", "20000"),
                                                                                 ("PointPush2", "256")]
