"""Checkpoints: an interrupted and resumed run equals an uninterrupted one; kill -9 and SIGTERM lose nothing."""

from __future__ import annotations

import json
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

import jax
import numpy as np

from tests.train._util import TOY, TOY_GROUP, comparable, records, run_train, stop_and_resume

pytestmark = TOY_GROUP

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _final_params(run_dir: pathlib.Path):
    """The train state of the last checkpoint, restored through the project's own code."""
    from opac2_jax.run.build import restore_run

    return restore_run(run_dir).state


def test_resume_is_exact(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    stop_and_resume(["--algo", "sac", *TOY, "--num-seeds", "2"], full, part)
    for k in range(2):
        for kind in ("metrics", "eval"):
            a, b = comparable(records(full, k, kind)), comparable(records(part, k, kind))
            assert a == b, (k, kind)
    sa, sb = _final_params(full), _final_params(part)
    assert int(sa.step) == int(sb.step) == 1000
    for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_restored_state_runs_the_fresh_states_programs(tmp_path):
    """Restored leaves keep the template's placement (uncommitted on one device), so a resumed run
    lowers the same programs as a fresh one and loads them from the compilation cache."""
    from opac2_jax.algos import ALGORITHMS
    from opac2_jax.training.checkpoint import Checkpointer
    from opac2_jax.training.loop import LoopSpec, Trainer
    from opac2_jax.run.build import init_inputs
    from opac2_jax.testing.toy_env import ToyPointGoal

    sac = ALGORITHMS["sac"]
    spec = LoopSpec(num_envs=2, utd=1, batch_size=16, buffer_size=64, val_buffer_size=8, val_every=4,
                    initial_steps=0, update_after=0, chunk_iterations=2)
    trainer = Trainer(ToyPointGoal(), sac, sac.Config(hidden=(8,)), spec)
    keys, hparams = init_inputs([0, 1], [sac.HParams()] * 2)
    fresh = trainer.init(keys, hparams)
    state, _ = trainer.chunk(fresh)
    ckpt = Checkpointer(tmp_path, keep=1, with_buffers=True)
    ckpt.save(state, {"step": int(state.step)})
    restored, _ = ckpt.restore(trainer.init(keys, hparams))
    ckpt.close()
    assert int(restored.step) == 4
    for x, y in zip(jax.tree.leaves(restored), jax.tree.leaves(state)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    placement = lambda tree: [(x.committed, x.sharding) for x in jax.tree.leaves(tree)]  # noqa: E731
    assert placement(restored) == placement(trainer.init(keys, hparams))
    lowered = lambda s: trainer.iterations.lower(s, np.int32(0)).as_text()  # noqa: E731
    assert lowered(restored) == lowered(trainer.init(keys, hparams))


def _start(out: pathlib.Path, steps: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, str(ROOT / "train.py"), "--algo", "td3", *TOY, "--checkpoint-every", "250",
           "--total-steps", str(steps), "--out", str(out)]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for_records(out: pathlib.Path, n: int, proc: subprocess.Popen, timeout: float = 300) -> None:
    path = out / "members" / "0" / "metrics.jsonl"
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.exists() and len(path.read_text().splitlines()) >= n:
            return
        assert proc.poll() is None, proc.stdout.read()
        time.sleep(0.2)
    raise AssertionError("training produced no records in time")


def _intact(out: pathlib.Path) -> list[int]:
    """Every line parses, steps strictly increase and the CSV mirrors the JSONL; returns the steps."""
    text = (out / "members" / "0" / "metrics.jsonl").read_text()
    assert text.endswith("\n")
    steps = [json.loads(line)["step"] for line in text.splitlines()]
    assert steps == sorted(set(steps))
    csv_lines = (out / "members" / "0" / "metrics.csv").read_text().splitlines()
    assert len(csv_lines) == len(steps) + 1
    return steps


def test_kill9_then_resume(tmp_path):
    out = tmp_path / "run"
    proc = _start(out, 100_000)
    _wait_for_records(out, 3, proc)
    time.sleep(random.uniform(0.0, 2.0))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    from opac2_jax.run.folder import read_jsonl
    written = [r["step"] for r in read_jsonl(out / "members" / "0" / "metrics.jsonl")]
    ckpts = sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    assert ckpts, "no checkpoint survived"
    last = ckpts[-1]
    assert max(written) - last <= 250  # at most the steps since the last checkpoint are lost
    assert run_train("--resume", str(out), "--total-steps", str(last + 500), "--no-progress") == 0
    steps = _intact(out)
    assert steps == list(range(250, last + 501, 250))


def test_sigterm_checkpoints_and_exits_zero(tmp_path):
    out = tmp_path / "run"
    proc = _start(out, 100_000)
    _wait_for_records(out, 2, proc)
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout
    assert "--resume" in stdout
    steps = _intact(out)
    ckpts = sorted(int(p.name) for p in (out / "checkpoints").iterdir() if p.name.isdigit())
    assert ckpts[-1] == steps[-1]


def test_a_checkpoint_from_before_an_env_metric_existed_restores_with_it_at_zero(tmp_path):
    """Env states gained `cost_exception` (the refused-step rule): a checkpoint written without it
    restores into today's state, every other leaf as saved and the new metric at its reset value."""
    from opac2_jax.algos import ALGORITHMS
    from opac2_jax.run.build import init_inputs
    from opac2_jax.testing.toy_env import ToyPointGoal
    from opac2_jax.training import checkpoint
    from opac2_jax.training.checkpoint import Checkpointer
    from opac2_jax.training.loop import LoopSpec, Trainer

    sac = ALGORITHMS["sac"]
    spec = LoopSpec(num_envs=2, utd=1, batch_size=16, buffer_size=64, val_buffer_size=8, val_every=4,
                    initial_steps=0, update_after=0, chunk_iterations=2, eval_slots=2, eval_episodes=1)
    trainer = Trainer(ToyPointGoal(), sac, sac.Config(hidden=(8,)), spec)
    keys, hparams = init_inputs([0, 1], [sac.HParams()] * 2)
    state, _ = trainer.chunk(trainer.init(keys, hparams))  # the toy env's states have no cost_exception
    ckpt = Checkpointer(tmp_path, keep=1, with_buffers=True)
    ckpt.save(state, {"step": int(state.step)})
    add = lambda s: s.replace(metrics={**s.metrics, "cost_exception": s.metrics["goal_met"] * 0 - 1})  # noqa: E731
    today = checkpoint._map_env_states(trainer.init(keys, hparams), lambda k, s: add(s))
    restored, meta = ckpt.restore(today)
    ckpt.close()
    assert meta.get("eval_slots") is not False and int(restored.step) == int(state.step)
    states = checkpoint._env_states(restored)
    assert len(states) == 2 and all(np.all(np.asarray(s.metrics["cost_exception"]) == -1) for s in states)
    for x, y in zip(jax.tree.leaves(checkpoint._without_added_metrics(restored)), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
