"""The persistent compilation cache of train.py: where it goes, how it is moved or turned off, and that a
second start-up of the same run loads its programs instead of compiling them."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest

import train
from opac2_jax.training import compile_cache
from tests.train._util import comparable, records, snapshot

ROOT = pathlib.Path(__file__).resolve().parents[2]
HOME = {"HOME": "/home/u"}


def test_the_folder_first_match_wins():
    choose = compile_cache.choose
    assert choose("auto", HOME) == (pathlib.Path("/home/u/.cache/opac2-jax/xla"), "default")
    assert choose("auto", {**HOME, "XDG_CACHE_HOME": "/xdg"})[0] == pathlib.Path("/xdg/opac2-jax/xla")
    jax_own = {**HOME, "JAX_COMPILATION_CACHE_DIR": "/jaxc"}
    assert choose("auto", jax_own) == (pathlib.Path("/jaxc"), "JAX_COMPILATION_CACHE_DIR")
    ours = {**jax_own, compile_cache.ENV: "/mine"}
    assert choose("auto", ours) == (pathlib.Path("/mine"), compile_cache.ENV)
    assert choose("/flag", ours) == (pathlib.Path("/flag"), "--compile-cache")
    for off in ("", "off", " off "):
        assert choose("auto", {**ours, compile_cache.ENV: off})[0] is None
    assert choose("off", ours) == (None, "--compile-cache off")


def test_an_unwritable_folder_is_refused_in_one_line(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = tmp_path / "run"
    before = snapshot(tmp_path)
    assert train.main(["--env", "ToyPointGoal", "--compile-cache", str(blocker / "xla"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --compile-cache {blocker / 'xla'}: the compilation cache "
                                               "folder is not writable"), err
    assert snapshot(tmp_path) == before


# A toy run whose chunk and evaluation compile in seconds.
RUN = ["--env", "ToyPointGoal", "--num-envs", "2", "--chunk-steps", "100", "--initial-steps", "50",
       "--update-after", "50", "--eval-every", "100", "--eval-episodes", "1", "--batch-size", "16",
       "--buffer-size", "500", "--val-buffer-size", "100", "--checkpoint-every", "0", "--no-progress",
       "--total-steps", "100"]


def _start_up(out: pathlib.Path, home: pathlib.Path) -> dict:
    """train.py as a user runs it: no cache setting of its own, the user's cache folder under `home`."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE"))
           and k != compile_cache.ENV}
    env.update(XDG_CACHE_HOME=str(home), JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "train.py", *RUN, "--out", str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"compilation cache: {home / 'opac2-jax' / 'xla'}" in proc.stdout
    return json.loads((out / "timing.json").read_text())


def test_the_second_start_up_loads_the_programs(tmp_path):
    home = tmp_path / "cache"
    first = _start_up(tmp_path / "first", home)
    entries = sorted(p.name for p in (home / "opac2-jax" / "xla").iterdir() if p.name.endswith("-cache"))
    assert any(e.startswith("jit__iterations") for e in entries), entries  # the training chunk
    second = _start_up(tmp_path / "second", home)
    # Measured on a busy 2-core CPU: 34 s against 9 s (the second still traces and lowers).
    assert second["compile_s"] < first["compile_s"] / 2, (first, second)
    for kind in ("metrics", "eval"):  # the loaded programs compute what the compiled ones did
        assert comparable(records(tmp_path / "first", kind=kind)) == comparable(records(tmp_path / "second", kind=kind))
    config = json.loads((tmp_path / "second" / "config.json").read_text())
    assert config["matmul_precision"] == "highest" and config["engine"] is None
