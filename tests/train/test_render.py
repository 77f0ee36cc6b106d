"""The rollout GIF of a trained run: restores the checkpoint, plays an episode, renders it offscreen."""

from __future__ import annotations

import pytest

from opac2_jax import render
from tests.train._util import run_train


def test_render_gif(tmp_path):
    if render.gl_backend() is None:
        pytest.skip("no offscreen OpenGL backend (EGL or OSMesa) on this machine")
    run = tmp_path / "run"
    assert run_train("--algo", "td3", "--env", "PointGoal2", "--num-envs", "2", "--total-steps", "500",
                     "--chunk-steps", "500", "--initial-steps", "500", "--update-after", "400", "--batch-size", "64",
                     "--buffer-size", "2000", "--val-buffer-size", "100", "--eval-every", "0",
                     "--checkpoint-every", "500", "--no-progress", "--out", str(run)) == 0
    out = tmp_path / "rollout.gif"
    assert render.main([str(run), "--out", str(out), "--every", "50", "--size", "96"]) == 0
    from PIL import Image

    img = Image.open(out)
    assert img.n_frames == 20 and img.size == (96, 96)
    assert out.stat().st_size > 1000


def test_render_refuses_a_non_run(tmp_path, capsys):
    assert render.main([str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err
