"""The rollout GIF of a trained run: restores the checkpoint, plays an episode, renders it offscreen."""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

from opac2_jax import render
from tests.train._util import SMOKE, run_train


def test_render_gif(tmp_path):
    backend = render.gl_backend()
    if backend is None:
        pytest.skip("no offscreen OpenGL backend (EGL or OSMesa) on this machine")
    run = tmp_path / "run"
    # The smoke test's configuration (same compiled chunk), stopped at 500 steps with a checkpoint.
    assert run_train("--algo", "opac2", *SMOKE, "--total-steps", "500", "--checkpoint-every", "500", "--out", str(run)) == 0
    out = tmp_path / "rollout.gif"
    # In a child process: this one has imported MuJoCo already, and MuJoCo fixes its GL backend then.
    res = subprocess.run([sys.executable, "-m", "opac2_jax.render", str(run), "--out", str(out), "--every", "50",
                          "--size", "96"], env={**os.environ, "MUJOCO_GL": backend}, capture_output=True, text=True,
                         cwd=pathlib.Path(__file__).resolve().parents[2], timeout=900)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "wrote" in res.stdout
    from PIL import Image

    img = Image.open(out)
    assert img.n_frames == 20 and img.size == (96, 96)
    assert out.stat().st_size > 1000


def test_render_refuses_a_non_run(tmp_path, capsys):
    assert render.main([str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err
