"""train.py end to end: OPAC² on PointGoal2 for 200 steps (100 of them updating) writes a full run directory;
SAC and TD3 go through the same path on the toy env.

One MJX chunk compile costs ~3 min of a 2-core CI machine, and the env/trainer interface is the
same for every algorithm (the algorithms are tested on their own in tests/algos), so only OPAC²
pays it, once: the rollout-GIF test renders from the same run's final checkpoint, and the sharded
PointGoal2 run (test_sharding.py) compares itself with the same configuration on one device."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from opac2_jax.report import render
from tests.train._util import MJX, TOY, TOY_GROUP, records, run_train


@pytest.fixture(scope="module")
def pointgoal2_run(tmp_path_factory) -> pathlib.Path:
    """The 200-step OPAC² smoke run, with an evaluation and a checkpoint at its end (for the render test)."""
    out = tmp_path_factory.mktemp("smoke") / "opac2"
    rc = run_train(*MJX, "--total-steps", "200", "--eval-every", "200", "--eval-episodes", "1",
                   "--checkpoint-every", "200", "--out", str(out))
    assert rc == 0
    return out


def test_pointgoal2_smoke(pointgoal2_run):
    algo, out = "opac2", pointgoal2_run
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == algo and cfg["env"] == "PointGoal2" and len(cfg["members"]) == 2
    assert cfg["members"][0]["hparams"]["beta"] == pytest.approx(0.075)
    timing = json.loads((out / "timing.json").read_text())
    assert timing["steps"] == 200 and timing["compile_s"] > 0
    for k in range(2):
        for name in ("metrics.jsonl", "metrics.csv", "eval.jsonl", "eval.csv"):
            assert (out / "members" / str(k) / name).stat().st_size > 0
        train_recs = records(out, k)
        assert [r["step"] for r in train_recs] == [100, 200]
        assert train_recs[-1]["updates"] == 100
        assert np.isfinite(train_recs[-1]["loss/q"])
        ev = records(out, k, "eval")[-1]
        assert ev["eval/length"] == 1000 and ev["eval_det/length"] == 1000
        assert ev["eval/reward"] == pytest.approx(ev["eval/incentive"] - 0.075 * ev["eval/cost"], abs=1e-3)
        assert np.isfinite(ev["diag/q_error"])
    # Two seeds are two different learners.
    assert records(out, 0)[-1]["loss/q"] != records(out, 1)[-1]["loss/q"]


def test_render_gif(pointgoal2_run, tmp_path):
    """The rollout GIF of a trained run: restores the checkpoint, plays an episode, renders it offscreen."""
    backend = render.gl_backend()
    if backend is None:
        pytest.skip("no offscreen OpenGL backend (EGL or OSMesa) on this machine")
    out = tmp_path / "rollout.gif"
    # In a child process: this one has imported MuJoCo already, and MuJoCo fixes its GL backend then.
    res = subprocess.run([sys.executable, "-m", "opac2_jax.render", str(pointgoal2_run), "--out", str(out),
                          "--every", "50", "--size", "96"], env={**os.environ, "MUJOCO_GL": backend},
                         capture_output=True, text=True, cwd=pathlib.Path(__file__).resolve().parents[2], timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    assert ": 20 frames," in res.stdout  # 1,000 steps, every 50th
    from PIL import Image, ImageSequence

    img = Image.open(out)  # Pillow merges identical neighbouring frames (a robot at rest, a label cut off at 96 px)
    assert 2 <= img.n_frames <= 20 and img.size == (96, 96)
    # ... and adds up their durations: all 20 frames of 50 steps x 20 ms are still there
    assert sum(frame.info["duration"] for frame in ImageSequence.Iterator(img)) == 20 * 1000
    assert out.stat().st_size > 1000


@TOY_GROUP
@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_toy_smoke(tmp_path, algo):
    out = tmp_path / algo
    assert run_train("--algo", algo, *TOY, "--num-seeds", "2", "--total-steps", "1000", "--out", str(out)) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == algo and len(cfg["members"]) == 2
    for k in range(2):
        train_recs = records(out, k)
        assert [r["step"] for r in train_recs] == [250, 500, 750, 1000]
        assert np.isfinite(train_recs[-1]["loss/q"]) and train_recs[-1]["updates"] > 0
        ev = records(out, k, "eval")[-1]
        assert ev["step"] == 1000 and np.isfinite(ev["eval/reward"]) and np.isfinite(ev["diag/q_error"])
    assert records(out, 0)[-1]["loss/q"] != records(out, 1)[-1]["loss/q"]
