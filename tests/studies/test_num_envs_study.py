"""The num_envs study runs the real loop at equal budgets and refuses bad input without writing."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from studies.trainer import num_envs_study

pytestmark = pytest.mark.studies


def test_study_counts_updates_and_scores_every_seed(tmp_path: Path) -> None:
    out = tmp_path / "study.json"
    args = ["--out", str(out), "--steps", "128", "--random-steps", "128", "--num-envs", "8", "--seeds", "2",
            "--algos", "sac"]
    assert num_envs_study.main(args) == 0
    result = json.loads(out.read_text())
    (row,) = result["rows"]
    # Updates start in the iteration whose env steps reach the 128 random ones: 128 + 8 per member.
    assert (row["algo"], row["num_envs"], row["updates"]) == ("sac", 8, 136)
    assert len(row["rewards"]) == 2 and all(math.isfinite(r) for r in row["rewards"])
    assert row["mean"] == pytest.approx(sum(row["rewards"]) / 2)
    assert result["scripted"] > result["still"]  # the yardsticks of the table's last column
    assert num_envs_study.main(args) == 2  # the result is never overwritten
    assert json.loads(out.read_text()) == result


def test_study_rejects_a_budget_that_num_envs_does_not_divide(tmp_path: Path) -> None:
    out = tmp_path / "bad.json"
    assert num_envs_study.main(["--out", str(out), "--steps", "100", "--num-envs", "16"]) == 2
    assert not out.exists()
