"""Shared helpers of the train.py tests: tiny toy-env runs that compile in seconds."""

from __future__ import annotations

import json
import pathlib

import jax
import pytest

import train

# A run small enough for CI: chunks of 250 env steps per member, updates from step 400 (a 500-step run
# compares its first 100 updates, before last-bit differences between batchings grow), evaluation and
# checkpoint every 2 chunks. Every toy test uses these sizes, so their programs are compiled once.
TOY = ["--env", "ToyPointGoal", "--num-envs", "5", "--chunk-steps", "250", "--initial-steps", "200",
       "--update-after", "400", "--eval-every", "500", "--eval-episodes", "2", "--batch-size", "64",
       "--buffer-size", "5000", "--val-buffer-size", "500", "--checkpoint-every", "500", "--no-progress"]

# OPAC² on PointGoal2, 2 members, chunks of 100 steps, updates from step 100: the smoke run (test_smoke.py,
# whose run also feeds the rollout-GIF test) and the 1-device reference of the sharded run (test_sharding.py).
# One configuration, so its chunk program is compiled once for both (through the compilation cache).
MJX = ["--algo", "opac2", "--env", "PointGoal2", "--num-seeds", "2", "--num-envs", "2", "--chunk-steps", "100",
       "--initial-steps", "100", "--update-after", "100", "--batch-size", "32", "--buffer-size", "1000",
       "--val-buffer-size", "100", "--no-progress"]

# The toy-run tests share compiled programs (the same TOY sizes, one or two members), in this process
# and in their train.py child processes through the compilation cache: they run in one xdist worker,
# in collection order, so each program is compiled once.
TOY_GROUP = pytest.mark.xdist_group("toy-trainer")

NONDETERMINISTIC = ("time", "perf/env_steps_per_s", "perf/updates_per_s")


def run_train(*args: str) -> int:
    """train.py's main in this process, lowering its programs as a fresh train.py process does.

    A process that traced the same functions before (an earlier run, an env test) lowers them with
    extra copies of shared sub-functions: the same program under another compilation-cache key,
    compiled again. Clearing JAX's in-process caches first lets every run, here or in a child
    process, load what another run of the same configuration compiled."""
    jax.clear_caches()
    return train.main(list(args))


def records(run_dir: pathlib.Path, member: int = 0, kind: str = "metrics") -> list[dict]:
    path = run_dir / "members" / str(member) / f"{kind}.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()]


def comparable(recs: list[dict]) -> list[dict]:
    """Records without the wall-clock fields, which no two runs share."""
    return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC} for r in recs]


def snapshot(path: pathlib.Path) -> dict[str, bytes]:
    """Every file under path with its bytes, to prove a refused command changed nothing."""
    if not path.exists():
        return {}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def assert_records_close(got: list[dict], want: list[dict], skip: tuple[str, ...] = (), rtol: float = 2e-3,
                         atol: float = 1e-4) -> None:
    """Same steps and keys, values equal to float tolerance (a vmap of 2 members batches matmuls
    differently from a vmap of 1, so the last bits differ and training amplifies them)."""
    import numpy as np

    got, want = comparable(got), comparable(want)
    assert [r["step"] for r in got] == [r["step"] for r in want]
    for rg, rw in zip(got, want):
        assert set(rg) - set(skip) == set(rw) - set(skip)
        for key, v in rw.items():
            if key in skip:
                continue
            if v is None:
                assert rg[key] is None, key
            else:
                np.testing.assert_allclose(rg[key], v, rtol=rtol, atol=atol, err_msg=key)


def stop_and_resume(args: list[str], full: pathlib.Path, part: pathlib.Path) -> None:
    """An uninterrupted 1,000-step run into `full`, and one stopped at its 500-step checkpoint and
    resumed to 1,000 into `part` (updates start at step 400: 100 of them before the stop)."""
    assert run_train(*args, "--total-steps", "1000", "--out", str(full)) == 0
    assert run_train(*args, "--total-steps", "500", "--out", str(part)) == 0
    assert run_train("--resume", str(part), "--total-steps", "1000", "--no-progress") == 0
