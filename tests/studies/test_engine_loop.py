"""The engines loop study's arithmetic on a run folder whose answer is known: whole default chunks,
the figures read from timing.json and config.json, and the 1M / 5M walls projected from them."""

from __future__ import annotations

import json
import pathlib

import pytest

from studies.trainer import engine_loop

pytestmark = pytest.mark.studies


class _Done:
    """A finished train.py process as the study sees one."""

    def __init__(self, out: pathlib.Path, wall: float, log: str = ""):
        self.out, self.log, self.wall, self.args = out, out.with_suffix(".log"), wall, ["python3", "train.py"]
        self.log.write_text(log)

    def poll(self) -> int:
        return 0


def test_whole_chunks_of_the_default_chunk():
    assert engine_loop.steps_of(256, 3) == 3 * 9984 and engine_loop.steps_of(64, 1) == 9984


def test_a_run_is_reported_and_projected(tmp_path):
    out = tmp_path / "time_CarGoal2_warp"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"engine": "warp"}))
    (out / "timing.json").write_text(json.dumps({"steps": 29952, "compile_s": 30.0, "train_s": 15.0, "eval_s": 10.0,
                                                 "env_steps_per_s": 2000.0, "eval_mode": "lanes"}))
    row = engine_loop.report("CarGoal2:warp", _Done(out, wall=90.0), 29952)
    assert row["rc"] == 0 and row["engine"] == "warp" and row["eval_mode"] == "lanes" and not row["overflow"]
    fixed = 90.0 - 15.0 - 10.0  # start-up and compile
    assert row["projected_wall_s"] == {"1000000": round(fixed + 500.0 + 10.0, 1),
                                       "5000000": round(fixed + 2500.0 + 10.0, 1)}
    stopped = engine_loop.report("x", _Done(tmp_path / "y", wall=1.0, log="the physics engine's contact or "
                                                                           "constraint buffers overflowed"), 1)
    assert stopped["overflow"] and "projected_wall_s" not in stopped
