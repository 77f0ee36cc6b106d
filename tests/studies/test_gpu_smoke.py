"""The GPU smoke job's logic on the toy task: four rows, the resume row killed after its half-way
checkpoint and resumed, the pass recorded for the commit; a failing row fails the job and writes no pass."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from studies.trainer import gpu_smoke, train_proc
from tests.train._util import ROOT, TOY_GROUP

BASE = ("--algo sac --env ToyPointGoal --num-envs 5 --chunk-steps 250 --initial-steps 200 --update-after 400 "
        "--eval-every 2500 --eval-episodes 2 --batch-size 64 --buffer-size 5000 --val-buffer-size 500")
pytestmark = [pytest.mark.studies, TOY_GROUP]


def _smoke(tmp_path, packed: str) -> tuple[int, dict]:
    out, marker = tmp_path / "gpu_smoke.json", tmp_path / "passed.json"
    rc = gpu_smoke.main(["--out", str(out), "--root", str(tmp_path / "runs"), "--steps", "5000", "--deadline", "400",
                         "--base", BASE, "--packed-envs", packed, "--precision", "highest",
                         "--passed-marker", str(marker)])
    return rc, json.loads(out.read_text())


def test_smoke_rows_pass_and_the_pass_is_recorded(tmp_path):
    rc, report = _smoke(tmp_path, "ToyPointGoal,ToyPointGoalWide")
    rows = {r["row"]: r for r in report["rows"]}
    assert rc == 0 and report["passed"], report
    assert list(rows) == ["readme", "packed", "tf32", "resume"]
    for r in rows.values():
        assert r["passed"] and r["steps"] == 5000 and r["eval_mode"] == "separate" and r["compile_s"] > 0
        assert r["env_steps_per_s_per_member"] > 0
    assert rows["packed"]["members"] == 2
    assert rows["resume"]["kill"] == "killed after its checkpoint at 1250" and len(rows["resume"]["commands"]) == 2
    assert "--resume" in rows["resume"]["commands"][1]
    assert json.loads((tmp_path / "passed.json").read_text())["commit"] == report["commit"]


def test_a_failing_row_fails_the_job(tmp_path):
    rc, report = _smoke(tmp_path, "ToyPointGoal,NoSuchTask")
    rows = {r["row"]: r for r in report["rows"]}
    assert rc == 1 and not report["passed"] and not rows["packed"]["passed"]
    assert rows["readme"]["passed"] and rows["resume"]["passed"]
    assert not (tmp_path / "passed.json").exists()


def _require_smoke(tmp_path, marker_commit: str | None, **env) -> subprocess.CompletedProcess:
    """`require_smoke` of studies/launch/engine.sh in this tree, with its marker in tmp_path."""
    marker = tmp_path / "passed.json"
    marker.unlink(missing_ok=True)
    if marker_commit is not None:
        marker.write_text(json.dumps({"commit": marker_commit}))
    return subprocess.run(["bash", "-c", ". studies/launch/engine.sh; require_smoke"], cwd=ROOT, text=True,
                          capture_output=True, env={**os.environ, "SMOKE_MARKER": str(marker), **env})


def test_long_runs_wait_for_a_smoke_pass_at_this_commit(tmp_path):
    commit = train_proc.this_commit()
    assert _require_smoke(tmp_path, commit).returncode == 0
    for marker in (None, "0" * 40):  # no pass, or one at another commit
        refused = _require_smoke(tmp_path, marker)
        assert refused.returncode == 1 and "bench_gpu.sh smoke" in refused.stderr
    assert _require_smoke(tmp_path, None, SKIP_SMOKE="1").returncode == 0
    start = subprocess.run(["bash", "studies/launch/run_gpu.sh", "start", "PointGoal2", "1000", "8"], cwd=ROOT,
                           text=True, capture_output=True, env={**os.environ, "SMOKE_MARKER": str(tmp_path / "none")})
    assert start.returncode == 3 and "refusing to start long runs" in start.stderr
