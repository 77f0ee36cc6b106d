"""train.py with several tasks: one program, one run folder per task as a single-task run writes it."""

from __future__ import annotations

import json

import pytest

from opac2_jax.report.load import load_run
from opac2_jax.run import folder as rundir
from tests.train._util import TOY, TOY_GROUP, assert_records_close, comparable, records, run_train, stop_and_resume

pytestmark = TOY_GROUP

PACKED = ["--env", "ToyPointGoal,ToyPointGoalWide", *TOY[2:]]  # TOY's sizes, two tasks in one program


def test_packed_run_writes_each_tasks_folder_as_its_own_run_would(tmp_path):
    packed, alone = tmp_path / "packed", tmp_path / "alone"
    assert run_train("--algo", "sac", *PACKED, "--num-seeds", "2", "--total-steps", "500", "--out", str(packed)) == 0
    assert run_train("--algo", "sac", *TOY, "--num-seeds", "2", "--total-steps", "500", "--out", str(alone)) == 0

    program = json.loads((packed / rundir.PROGRAM).read_text())
    assert [t["env"] for t in program["tasks"]] == ["ToyPointGoal", "ToyPointGoalWide"]
    for task in program["tasks"]:
        task_dir = packed / task["dir"]
        config = rundir.read_config(task_dir)
        assert config["env"] == task["env"] and config["program"] == ".."
        assert [m["seed"] for m in config["members"]] == [0, 1]
        members = load_run(task_dir)  # the readers of results/ take a task's folder as a run folder
        assert [m.index for m in members] == [0, 1] and all(m.eval for m in members)
    wide = rundir.read_config(packed / program["tasks"][1]["dir"])
    assert [m["hparams"]["beta"] for m in wide["members"]] == pytest.approx([0.05, 0.05])  # β of its own task

    narrow = packed / program["tasks"][0]["dir"]
    for k in range(2):  # the narrow task's members learn what they learn alone
        for kind in ("metrics", "eval"):
            assert_records_close(records(narrow, k, kind), records(alone, k, kind))


def test_packed_run_resumes_exactly(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    stop_and_resume(["--algo", "sac", *PACKED, "--num-seeds", "1"], full, part)
    for task in ("ToyPointGoal", "ToyPointGoalWide"):
        for kind in ("metrics", "eval"):
            a, b = comparable(records(full / task, 0, kind)), comparable(records(part / task, 0, kind))
            assert a == b and a[-1]["step"] == 1000, (task, kind)


@pytest.mark.parametrize("envs, message", [
    ("PointGoal2,DoggoGoal2", "tasks in one program must share the action size (PointGoal2 2, DoggoGoal2 12)"),
    ("ToyPointGoal,PointGoal2", "tasks in one program must share the action size (ToyPointGoal 1, PointGoal2 2)"),
])
def test_mixed_action_sizes_are_refused_in_one_line(tmp_path, capsys, envs, message):
    assert run_train("--env", envs, "--out", str(tmp_path / "r")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "r").exists()
