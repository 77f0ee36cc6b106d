"""A write into the run folder that fails (a full disk, a read-only or vanished folder): one line and
exit code 5, the partial checkpoint removed, the last complete one resumable, the records parseable."""

from __future__ import annotations

import errno
import os
import pathlib
import shutil
import subprocess
import sys
import time

import pytest

from opac2_jax.run import folder as rundir
from opac2_jax.run.write_failure import EXIT_CODE
from tests.train._util import ROOT, TOY, TOY_GROUP, refused, run_train

pytestmark = TOY_GROUP

RUN = ["--algo", "td3", *TOY]


def _checkpoints(run_dir: pathlib.Path) -> list[str]:
    """Every entry of the checkpoint directory: complete steps and any temporary one left behind."""
    return sorted(p.name for p in rundir.checkpoints_dir(run_dir).iterdir())


def _records_agree(run_dir: pathlib.Path) -> list[int]:
    """The training records parse, the JSONL and its CSV twin hold the same steps; returns them."""
    member = rundir.member_dir(run_dir, 0)
    steps = [r["step"] for r in rundir.read_jsonl(member / "metrics.jsonl")]
    assert [int(r["step"]) for r in rundir.read_csv(member / "metrics.csv")] == steps
    assert (member / "metrics.jsonl").read_text().endswith("\n")
    return steps


def _one_error_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1 and err.strip().endswith(lines[0]), err
    return lines[0]


# ---------------------------------------------------------------------------------- injected errors
def test_a_failed_checkpoint_is_removed_and_the_last_one_resumes(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    write_json = rundir.write_json

    def full_at_1000(path: pathlib.Path, obj) -> None:
        if path.name == "sizes.json" and path.parent.name == "1000":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        write_json(path, obj)

    monkeypatch.setattr(rundir, "write_json", full_at_1000)
    capsys.readouterr()
    assert run_train(*RUN, "--total-steps", "1500", "--out", str(out)) == EXIT_CODE
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("error: writing the checkpoint at step 1,000 failed: [Errno 28] No space left on device")
    assert f"the last complete checkpoint is step 500 ({out / 'checkpoints' / '500'})" in line
    assert line.endswith(f"once space is freed, resume with: python train.py --resume {out}")
    assert _checkpoints(out) == ["500"]  # step 1000 removed whole
    assert _records_agree(out)[-1] == 1000
    monkeypatch.undo()
    assert run_train("--resume", str(out), "--total-steps", "1500", "--no-progress") == 0
    assert _records_agree(out) == list(range(250, 1501, 250))


def test_a_failed_record_is_taken_out_of_both_files(tmp_path, capsys, monkeypatch):
    """The folder turns read-only mid-run (EROFS), halfway through a record's CSV line."""
    out = tmp_path / "run"
    append = rundir._append

    def read_only_at_750(path: pathlib.Path, text: str) -> None:
        if path.name == "metrics.csv" and text.startswith("750,"):
            append(path, text[: len(text) // 2])  # a torn write
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        append(path, text)

    monkeypatch.setattr(rundir, "_append", read_only_at_750)
    capsys.readouterr()
    assert run_train(*RUN, "--total-steps", "1000", "--out", str(out)) == EXIT_CODE
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("error: writing the metrics records at step 750 failed: [Errno 30] Read-only file system")
    assert "the last complete checkpoint is step 500" in line and "once the folder is writable again" in line
    assert _records_agree(out) == [250, 500]
    assert _checkpoints(out) == ["500"]
    monkeypatch.undo()
    assert run_train("--resume", str(out), "--total-steps", "1000", "--no-progress") == 0
    assert _records_agree(out) == [250, 500, 750, 1000]


def test_tracebacks_only_when_asked(tmp_path, capsys, monkeypatch):
    def full(path: pathlib.Path, obj) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(rundir, "write_json", full)
    monkeypatch.setenv("OPAC2_JAX_DEBUG", "1")
    capsys.readouterr()
    assert run_train(*RUN, "--total-steps", "250", "--out", str(tmp_path / "run")) == EXIT_CODE
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("error: writing config.json")
    assert "no checkpoint was written" in err


# ---------------------------------------------------------------------------------- a real filesystem
def _start(out: pathlib.Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, str(ROOT / "train.py"), *RUN, "--checkpoint-every", "1000", "--total-steps", "100000",
           *extra, "--out", str(out)]
    return subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _wait_for_checkpoint(proc: subprocess.Popen, out: pathlib.Path, step: int) -> None:
    """Until checkpoint `step` is complete (its sizes.json is written last)."""
    deadline = time.monotonic() + 600
    while not (rundir.checkpoints_dir(out) / str(step) / "sizes.json").exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline
        time.sleep(0.05)


@pytest.fixture
def tmpfs(tmp_path):
    """A 64 MiB tmpfs, where this test may mount one (root, a mount namespace); else skipped."""
    mount = tmp_path / "fs"
    mount.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)], capture_output=True)
    if res.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_disk(tmpfs, capsys):
    out = tmpfs / "run"
    proc = _start(out)
    _wait_for_checkpoint(proc, out, 1000)
    free = os.statvfs(tmpfs)
    filler = tmpfs / "filler"
    fd = os.open(filler, os.O_CREAT | os.O_WRONLY)
    try:  # room for a few records, none for the 2 MB checkpoint at step 2000
        os.posix_fallocate(fd, 0, free.f_bavail * free.f_frsize - 256 * 1024)
    finally:
        os.close(fd)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == EXIT_CODE, err
    line = _one_error_line(err)
    assert line.startswith("error: writing the checkpoint at step 2,000 failed: [Errno 28] No space left on device")
    assert "the last complete checkpoint is step 1,000" in line and "once space is freed" in line
    assert _checkpoints(out) == ["1000"]
    assert _records_agree(out)[-1] == 2000
    filler.unlink()
    capsys.readouterr()
    assert run_train("--resume", str(out), "--total-steps", "2500", "--no-progress") == 0
    assert _checkpoints(out) == ["1000", "2000", "2500"]
    assert _records_agree(out) == list(range(250, 2501, 250))


def test_a_read_only_folder_is_refused_before_jax(tmpfs):
    """A folder that turned read-only (a kernel cannot remount a filesystem with files open for
    writing, so the run is killed first): the resume is refused at once, and resumes once writable."""
    out = tmpfs / "run"
    proc = _start(out)
    _wait_for_checkpoint(proc, out, 1000)
    proc.kill()
    proc.communicate()
    subprocess.run(["mount", "-o", "remount,ro", str(tmpfs)], check=True)
    try:
        msg, took = refused("--resume", str(out))
        assert f"{out} is not writable: Read-only file system" in msg and took < 15
        msg, _ = refused(*RUN, "--out", str(tmpfs / "fresh"))
        assert "Read-only file system" in msg
    finally:
        subprocess.run(["mount", "-o", "remount,rw", str(tmpfs)], check=True)
    assert run_train("--resume", str(out), "--total-steps", "1500", "--no-progress") == 0
    assert _records_agree(out) == list(range(250, 1501, 250))


def test_a_vanished_folder(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    _wait_for_checkpoint(proc, out, 1000)
    shutil.rmtree(out)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == EXIT_CODE, err
    line = _one_error_line(err)
    assert "[Errno 2] No such file or directory" in line and f"{out} no longer exists" in line
