"""sweeps/programs.py: which runs of a sweep share one train.py program, where each run's folder is
(the RunPlan's task folder), and what a partly finished group trains next. Folders are written by
hand here; nothing trains."""

from __future__ import annotations

import json
import pathlib

import pytest

from opac2_jax.run import plan as plan_lib
from opac2_jax.run.flags import TrainConfig
from sweeps import programs
from sweeps import run as sweep

ROOT = pathlib.Path(__file__).resolve().parents[2]
POINT_CAR = ["PointGoal2", "PointButton2", "PointPush2", "CarGoal2", "CarButton2", "CarPush2"]
DOGGO = ["DoggoGoal2", "DoggoButton2", "DoggoPush2"]


def sweep_file(tmp_path: pathlib.Path, grid: str, defaults: str = "num_seeds = 5\ntotal_steps = 6400\n") -> pathlib.Path:
    f = tmp_path / "s.toml"
    f.write_text(f'name = "s"\nfigure = "test"\n[defaults]\n{defaults}[grid]\n{grid}')
    return f


def groups_of(path: pathlib.Path) -> list[programs.Group]:
    return programs.groups(sweep.load(path)[1])


def test_main_sweep_packs_point_with_car_and_doggo_apart_per_algorithm():
    found = groups_of(ROOT / "sweeps" / "main.toml")
    assert [(g.runs[0].settings["algo"], g.envs) for g in found] == [
        (algo, envs) for algo in ("opac2", "sac", "td3") for envs in (POINT_CAR, DOGGO)]


def test_any_other_differing_setting_keeps_runs_apart(tmp_path):
    found = groups_of(sweep_file(tmp_path, 'env = ["PointGoal2", "CarGoal2"]\nalgo = ["sac"]\nnum_q = [1, 2]\n'))
    assert [(g.runs[0].settings["num_q"], g.envs) for g in found] == [(1, ["PointGoal2", "CarGoal2"]),
                                                                     (2, ["PointGoal2", "CarGoal2"])]
    assert found[0].name == "sac/{PointGoal2,CarGoal2}/num_q=1"


def test_runs_that_cannot_share_a_program_train_alone(tmp_path):
    """The toy task trains alone; an env that is no grid key leaves nothing to pack and keeps <root>/<run name>."""
    toy = groups_of(sweep_file(tmp_path, 'env = ["ToyPointGoal", "PointGoal2"]\n'))
    assert [g.envs for g in toy] == [["ToyPointGoal"], ["PointGoal2"]]
    assert toy[0].run_dir(tmp_path, toy[0].runs[0]) == tmp_path / "ToyPointGoal"
    fixed = groups_of(sweep_file(tmp_path, 'algo = ["opac2", "td3"]\n', 'env = "PointGoal2"\nnum_seeds = 2\n'))
    assert [len(g.runs) for g in fixed] == [1, 1]
    assert [g.run_dir(tmp_path, g.runs[0]) for g in fixed] == [tmp_path / "opac2", tmp_path / "td3"]


def test_run_folders_are_the_run_plans_task_folders(tmp_path):
    """Packed (train.py --env A,B,C --out GROUP) or alone (--out its folder), a run lands in one folder."""
    for g in groups_of(sweep_file(tmp_path, 'env = ["PointGoal2", "CarPush2", "DoggoGoal2"]\nalgo = ["opac2"]\n')):
        (step,) = programs.steps(g, tmp_path)[1]
        plan = plan_lib.resolve(TrainConfig(**step.settings, out=step.out), check_run_dir=False)
        assert [t.run_dir for t in plan.tasks] == [g.run_dir(tmp_path, r) for r in g.runs]
        for r in g.runs:
            alone = plan_lib.resolve(TrainConfig(**r.settings, out=g.run_dir(tmp_path, r)), check_run_dir=False)
            assert alone.tasks[0].run_dir == g.run_dir(tmp_path, r)
    assert g.run_dir(tmp_path, g.runs[0]) == tmp_path / "opac2" / "Doggo" / "DoggoGoal2"


# --------------------------------------------------------------------------- folders written by hand
def write_run(run_dir: pathlib.Path, steps: int | None, checkpoints: bool = False, packed: bool = False) -> None:
    """A run folder: config.json, timing.json at `steps` (none if None), checkpoints/ if asked."""
    run_dir.mkdir(parents=True, exist_ok=True)
    config = {"algo": "opac2", "env": run_dir.name, "members": [{}], **({"program": ".."} if packed else {})}
    (run_dir / "config.json").write_text(json.dumps(config))
    if steps is not None:
        (run_dir / "timing.json").write_text(json.dumps({"steps": steps}))
    if checkpoints:
        (run_dir / "checkpoints").mkdir()


def write_program(group: programs.Group, root: pathlib.Path, steps: dict[str, int | None]) -> pathlib.Path:
    """The group's program folder as train.py leaves it: program.json, checkpoints/, a task folder per run."""
    folder = group.folder(root)
    for r in group.runs:
        write_run(group.run_dir(root, r), steps.get(r.env), packed=True)
    (folder / "program.json").write_text(json.dumps(
        {"train_config": {}, "tasks": [{"env": e, "dir": e, "members": [i * 5, 5]} for i, e in enumerate(group.envs)]}))
    (folder / "checkpoints").mkdir()
    return folder


@pytest.fixture
def point_car(tmp_path) -> tuple[pathlib.Path, programs.Group]:
    """One group of three runs of 6,400 steps: opac2 on PointGoal2, PointPush2 and CarGoal2."""
    path = sweep_file(tmp_path, 'env = ["PointGoal2", "PointPush2", "CarGoal2"]\nalgo = ["opac2"]\n')
    (group,) = groups_of(path)
    return path, group


def test_a_fresh_group_trains_as_one_program(tmp_path, point_car):
    _, g = point_car
    done, todo = programs.steps(g, tmp_path)
    assert done == [] and len(todo) == 1 and not todo[0].resume
    cmd = todo[0].command()
    assert cmd[cmd.index("--env") + 1] == "PointGoal2,PointPush2,CarGoal2"
    assert cmd[cmd.index("--out") + 1] == str(tmp_path / "opac2" / "Point+Car")
    _, alone = programs.steps(g, tmp_path, pack=False)
    assert [s.command()[s.command().index("--out") + 1] for s in alone] == [
        str(tmp_path / "opac2" / "Point+Car" / e) for e in ("PointGoal2", "PointPush2", "CarGoal2")]


def test_a_partly_trained_program_resumes_whole(tmp_path, point_car):
    """Stopped mid-way (one task's timing written at the end step, the others short of it): the
    program resumes from its folder, to the sweep's step count, even under --no-pack."""
    _, g = point_car
    folder = write_program(g, tmp_path, {"PointGoal2": 6400, "PointPush2": 3200, "CarGoal2": 3200})
    assert [programs.run_status(g, r, tmp_path) for r in g.runs] == ["done", "partial", "partial"]
    assert programs.group_status(g, tmp_path) == "partial"
    for pack in (True, False):
        done, todo = programs.steps(g, tmp_path, pack)
        assert [r.env for r in done] == ["PointGoal2"] and len(todo) == 1
        assert todo[0].resume and todo[0].command()[2:6] == ["--resume", str(folder), "--total-steps", "6400"]


def test_a_finished_program_is_skipped_run_by_run(tmp_path, point_car, capsys, monkeypatch):
    path, g = point_car
    write_program(g, tmp_path / "s", {e: 6400 for e in g.envs})
    calls: list[list[str]] = []
    monkeypatch.setattr(sweep.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert sweep.main([str(path), "--out", str(tmp_path)]) == 0
    assert calls == [] and capsys.readouterr().out.count("skip (done)") == 3


def test_a_group_with_runs_trained_alone_finishes_the_others_alone(tmp_path, point_car, capsys, monkeypatch):
    """One run done and one partial on their own (--no-pack earlier): the group's folder is taken, so
    the partial run resumes from its own folder and the new one trains alone into its folder."""
    path, g = point_car
    root = tmp_path / "s"
    write_run(g.run_dir(root, g.runs[0]), 6400)
    write_run(g.run_dir(root, g.runs[1]), 3200, checkpoints=True)
    assert [programs.run_status(g, r, root) for r in g.runs] == ["done", "partial", "new"]
    calls: list[list[str]] = []
    monkeypatch.setattr(sweep.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert sweep.main([str(path), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "skip (done): opac2/PointGoal2" in out
    assert calls[0][2:4] == ["--resume", str(g.run_dir(root, g.runs[1]))]
    assert calls[1][calls[1].index("--env") + 1] == "CarGoal2"
    assert calls[1][calls[1].index("--out") + 1] == str(g.run_dir(root, g.runs[2])) and len(calls) == 2


def test_under_no_pack_a_program_resumes_in_the_shard_of_its_first_run(tmp_path, point_car, monkeypatch):
    path, g = point_car
    write_program(g, tmp_path / "s", {e: 3200 for e in g.envs})
    calls: list[list[str]] = []
    monkeypatch.setattr(sweep.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    for i in range(3):
        assert sweep.main([str(path), "--out", str(tmp_path), "--no-pack", "--shard", f"{i}/3"]) == 0
    assert [c[2:4] for c in calls] == [["--resume", str(g.folder(tmp_path / "s"))]]


def test_a_program_of_other_tasks_in_the_groups_folder_is_refused(tmp_path, point_car, capsys):
    path, g = point_car
    folder = write_program(g, tmp_path / "s", {})
    (folder / "program.json").write_text(json.dumps({"train_config": {}, "tasks": [{"env": "PointGoal2"}]}))
    assert sweep.main([str(path), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: {folder} holds a program of PointGoal2, the sweep's group is PointGoal2,PointPush2,CarGoal2; "
        "move that folder away to train the group")
