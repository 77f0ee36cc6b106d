"""Bad input: one readable line on stderr, exit code 2, and nothing written or overwritten."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from tests.train._util import TOY, TOY_GROUP, run_train, snapshot

# A refused resume must leave nothing running behind it (orbax reads that call back into a closed loop).
pytestmark = [TOY_GROUP, pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")]

CASES = {
    "unknown_algo": ["--algo", "ppo"],
    "unknown_env": ["--env", "PointCircle2"],
    "bad_number": ["--num-seeds", "abc"],
    "unknown_flag": ["--bogus", "1"],
    "zero_steps": ["--total-steps", "0"],
    "negative_seeds": ["--num-seeds", "-1"],
    "zero_envs": ["--num-envs", "0"],
    "batch_over_buffer": ["--batch-size", "512", "--buffer-size", "256"],
    "num_q_for_opac2": ["--algo", "opac2", "--num-q", "1"],
    "td3_flag_for_sac": ["--algo", "sac", "--policy-noise", "0.3"],
    "variant_for_td3": ["--algo", "td3", "--variant", "no_v"],
    "bad_hparam_list": ["--beta", "0,x"],
    "resume_and_overwrite": ["--resume", "somewhere", "--overwrite"],
    "bad_physics": ["--physics", "timestep"],
    "negative_timeout": ["--first-chunk-timeout", "-1"],
    "unknown_precision": ["--matmul-precision", "fp16"],
    # the CPU backend has no TF32 matmul and computes bf16 ones in fp32 (tests/train/test_precision.py)
    "tf32_on_cpu": ["--matmul-precision", "tf32"],
    "bf16_on_cpu": ["--matmul-precision", "bf16"],
}


def _check_refusal(capsys, args, watched):
    before = snapshot(watched)
    assert run_train(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert snapshot(watched) == before
    return err[0]


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_arguments(tmp_path, capsys, case):
    out = tmp_path / "out"
    _check_refusal(capsys, [*CASES[case], "--out", str(out)], tmp_path)
    assert not out.exists()


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "done"
    assert run_train("--algo", "td3", *TOY, "--total-steps", "500", "--out", str(out)) == 0
    return out


def _copy(run, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(run, dst)
    return dst


def test_out_is_an_existing_run(finished_run, tmp_path, capsys):
    run = _copy(finished_run, tmp_path)
    msg = _check_refusal(capsys, ["--algo", "td3", *TOY, "--total-steps", "500", "--out", str(run)], tmp_path)
    assert "--resume" in msg and "--overwrite" in msg


def test_resume_missing_dir(tmp_path, capsys):
    _check_refusal(capsys, ["--resume", str(tmp_path / "nope")], tmp_path)


def test_resume_not_a_run(tmp_path, capsys):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("mine")
    _check_refusal(capsys, ["--resume", str(tmp_path / "junk")], tmp_path)


def test_resume_conflicting_config(finished_run, tmp_path, capsys):
    run = _copy(finished_run, tmp_path)
    msg = _check_refusal(capsys, ["--resume", str(run), "--algo", "sac"], tmp_path)
    assert "conflicts" in msg


def test_resume_corrupt_checkpoint(finished_run, tmp_path, capsys):
    run = _copy(finished_run, tmp_path)
    latest = max((p for p in (run / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    for f in latest.rglob("*"):  # garbage of the same size: orbax's own reads must refuse it
        if f.is_file() and f.name != "sizes.json" and f.stat().st_size > 0:
            f.write_bytes((b"\x00garbage" * (f.stat().st_size // 8 + 1))[:f.stat().st_size])
    msg = _check_refusal(capsys, ["--resume", str(run), "--no-progress"], tmp_path)
    assert "checkpoint" in msg and "is incomplete" not in msg


def test_resume_truncated_checkpoint(finished_run, tmp_path, capsys):
    run = _copy(finished_run, tmp_path)
    latest = max((p for p in (run / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    files = sorted((f for f in latest.rglob("*") if f.is_file()), key=lambda f: -f.stat().st_size)
    with open(files[0], "r+b") as fh:
        fh.truncate(files[0].stat().st_size // 2)
    msg = _check_refusal(capsys, ["--resume", str(run), "--no-progress"], tmp_path)
    assert "is incomplete" in msg and files[0].name in msg


def test_resume_without_checkpoints(finished_run, tmp_path, capsys):
    run = _copy(finished_run, tmp_path)
    shutil.rmtree(run / "checkpoints")
    _check_refusal(capsys, ["--resume", str(run)], tmp_path)


def test_unwritable_out(tmp_path, capsys):
    # Tests may run as root, which ignores permission bits: a path under a regular file can never be created.
    blocker = tmp_path / "file"
    blocker.write_text("x")
    msg = _check_refusal(capsys, ["--algo", "td3", *TOY, "--out", str(blocker / "run")], tmp_path)
    assert "not writable" in msg


def test_bad_sweep_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nfigure = "y"\n[grid]\nalgo = ["opac2", "dqn"]\n')
    res = subprocess.run([sys.executable, "-m", "sweeps.run", str(bad), "--dry-run"], capture_output=True,
                         text=True, cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "dqn" in lines[0]
