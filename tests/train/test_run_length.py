"""A run stops at --total-steps, ends with an evaluation whatever --eval-every is, and reports its
progress on a steady clock when stdout is not a terminal."""

from __future__ import annotations

import json

import numpy as np

from opac2_jax.run import console
from opac2_jax.run import launch as runner
from tests.train._util import TOY, TOY_GROUP, records, run_train


@TOY_GROUP  # the toy tests' SAC programs (two seeds)
def test_stops_at_total_steps_with_a_final_evaluation(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(console.Progress, "PLAIN_EVERY_S", 0.0)  # a plain line after every call
    out = tmp_path / "run"
    args = [a for a in TOY if a != "--no-progress"]
    # 5 envs: 432 steps round up to 435, the second chunk is shortened, no evaluation is scheduled.
    assert run_train("--algo", "sac", *args, "--num-seeds", "2", "--total-steps", "432", "--eval-every", "100000", "--out", str(out)) == 0
    printed = capsys.readouterr().out
    assert "--total-steps 432 is not a multiple of --num-envs 5: the run stops at 435 steps" in printed
    assert [r["step"] for r in records(out)] == [250, 435]
    assert json.loads((out / "timing.json").read_text())["steps"] == 435
    (ev,) = records(out, 0, "eval")
    assert ev["step"] == 435
    assert np.isfinite(ev["diag/q_error"])
    assert "diag/td_val_mean" in ev  # None here: 435 steps leave fewer held-out transitions than a batch
    # Every env starts together and the 50-step episodes end at step 250, the first chunk's end: the
    # second chunk's line still gives them, with the step they finished at.
    chunk_lines = [ln for ln in printed.splitlines() if ln.startswith("step ")]
    assert [ln.split("reward")[0].split() for ln in chunk_lines] == [
        ["step", "250", "episodes", "@", "250"], ["step", "435", "episodes", "@", "250"]], chunk_lines
    lines = [ln for ln in printed.splitlines() if ln.startswith("progress ")]
    assert lines and lines[-1].startswith("progress       435/435 steps (100.0%)"), lines


@TOY_GROUP
def test_episode_length_sets_training_and_evaluation_episodes(tmp_path):
    """--episode-length 25 halves the toy env's 50-step episodes: the 250 steps of the first chunk
    end two episodes in each of its 5 envs, each evaluation episode is 25 steps, and the run's
    config keeps the length, so a resume plays the same episodes."""
    out = tmp_path / "run"
    assert run_train("--algo", "sac", *TOY, "--episode-length", "25", "--total-steps", "250", "--out", str(out)) == 0
    (train,) = records(out)
    assert train["train/episode_length"] == 25 and train["train/episodes"] == 10
    (ev,) = records(out, 0, "eval")
    assert ev["eval/length"] == 25 and ev["eval_det/length"] == 25
    assert json.loads((out / "config.json").read_text())["train_config"]["episode_length"] == 25


def test_call_sizer_aims_at_a_few_seconds():
    sizer = runner.CallSizer(most=100)
    assert sizer.next(50) == 1  # first call: one iteration, whatever the device
    sizer.record(1, runner.CallSizer.CALL_SECONDS / 20)
    assert sizer.next(50) == 20
    assert sizer.next(7) == 7  # never past the end of the window
    sizer.record(20, 1e-9)
    assert sizer.next(1000) == 100  # never more than one chunk
    sizer.record(100, 1000.0)
    assert sizer.next(1000) == 1
