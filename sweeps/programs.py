"""A sweep's runs as train.py programs: which runs share one, where each run's folder is, and what
each needs next (nothing, a fresh start, or the resume of its folder).

Runs that differ only in their env, on envs of one action size (Point and Car; Doggo apart), form a
group that trains as one program, `train.py --env A,B,C --out GROUP`; the RunPlan gives each task
the run folder GROUP/<env>, so that is each run's folder whether its group trains packed or every
run alone (`--no-pack`). Under a sweep's root:

    <other grid values>/<robots>/<env>/     e.g. opac2/Point+Car/PointGoal2, opac2/Doggo/DoggoGoal2
    <run name>/                             a run whose env is no grid key, or the toy task

A run is done when its timing.json reaches the end step. A group with nothing on disk trains as one
program; one whose folder holds a program (program.json) resumes it while it has checkpoints; any
other group trains its unfinished runs alone, each resumed where it has its own checkpoints.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys
from typing import Any, Sequence

from opac2_jax.run import folder as rundir
from opac2_jax.run.checks import validate
from opac2_jax.run.flags import TEST_ENVS, ConfigError, TrainConfig

TRAIN = pathlib.Path(__file__).resolve().parents[1] / "train.py"  # sweeps run from a checkout
DONE, PARTIAL, NEW = "done", "partial", "new"


class SweepError(ValueError):
    """A sweep file that cannot be run."""


@dataclasses.dataclass(frozen=True)
class Run:
    """One row of a sweep: its name (the grid values in key order) and its train.py settings."""

    name: str
    settings: dict[str, Any]
    keys: tuple[str, ...] = ()  # the grid keys, in the order of the name's parts

    @property
    def env(self) -> str:
        return str(self.settings.get("env", TrainConfig().env))

    @property
    def packable(self) -> bool:
        """Whether it may share a program: its env is a grid key and one Safety Gym task."""
        return "env" in self.keys and "," not in self.env and self.env not in TEST_ENVS

    @property
    def config(self) -> TrainConfig:
        return TrainConfig(**self.settings)

    def others(self) -> tuple[str, ...]:
        """The parts of its name but the env's."""
        return tuple(part for k, part in zip(self.keys, self.name.split("/")) if k != "env")

    def args(self, out: pathlib.Path) -> list[str]:
        """train.py's flags for its settings, trained into `out`."""
        return flags(self.settings) + ["--out", str(out)]


def flags(settings: dict[str, Any]) -> list[str]:
    """train.py's flags for sweep settings: --key value, booleans as --key / --no-key."""
    out = []
    for k, v in sorted(settings.items()):
        flag = "--" + k.replace("_", "-")
        if isinstance(v, bool):
            out.append(flag if v else "--no-" + k.replace("_", "-"))
        else:
            out += [flag, str(v)]
    return out


def pack_key(run: Run) -> tuple:
    """What runs must share to train in one program: every setting but env, and the env's action size."""
    import envs_mjx

    if not run.packable:
        return ("alone", run.name)
    rest = tuple(sorted((k, repr(v)) for k, v in run.settings.items() if k != "env"))
    return (rest, envs_mjx.action_size(run.env))


def robot(env: str) -> str:
    """The robot of a task name ('CarPush2' -> 'Car'): what names a group's folder."""
    import envs_mjx

    return next(r for r in envs_mjx.ROBOTS if env.startswith(r))


@dataclasses.dataclass(frozen=True)
class Group:
    """Runs that can train as one program, in sweep order; a run that cannot is a group of one."""

    runs: tuple[Run, ...]

    @property
    def packable(self) -> bool:
        return self.runs[0].packable

    @property
    def envs(self) -> list[str]:
        return [r.env for r in self.runs]

    @property
    def name(self) -> str:
        """Its run's name, or its runs' with their envs in braces: 'opac2/{PointGoal2,CarGoal2}'."""
        if len(self.runs) == 1:
            return self.runs[0].name
        first = self.runs[0]
        envs = "{" + ",".join(self.envs) + "}"
        return "/".join(envs if k == "env" else part for k, part in zip(first.keys, first.name.split("/")))

    def folder(self, root: pathlib.Path) -> pathlib.Path:
        """The program's --out: <other grid values>/<its robots joined by '+'> under `root`."""
        if not self.packable:
            return root / self.runs[0].name
        robots = list(dict.fromkeys(robot(e) for e in self.envs))
        return root.joinpath(*self.runs[0].others(), "+".join(robots))

    def run_dir(self, root: pathlib.Path, run: Run) -> pathlib.Path:
        """A run's folder: the task folder <group folder>/<env> the RunPlan gives it."""
        return self.folder(root) / run.env if self.packable else self.folder(root)

    def program_settings(self, runs: Sequence[Run]) -> dict[str, Any]:
        """The settings of one program training `runs`: theirs, with --env the comma list of their envs."""
        return {**runs[0].settings, "env": ",".join(r.env for r in runs)} if len(runs) > 1 else runs[0].settings


def groups(runs: Sequence[Run]) -> list[Group]:
    """A sweep's groups, in the order of their first run; SweepError where one would not run as one
    program (checked as train.py would)."""
    out: dict[Any, list[Run]] = {}
    for r in runs:
        out.setdefault(pack_key(r), []).append(r)
    found = [Group(tuple(g)) for g in out.values()]
    for g in found:
        if len(g.runs) > 1:
            try:
                validate(TrainConfig(**g.program_settings(g.runs)))
            except ConfigError as exc:
                raise SweepError(f"program {g.name}: {exc}")
    return found


def finished(run_dir: pathlib.Path, end_step: int) -> bool:
    timing = rundir.read_timing(run_dir)
    return timing is not None and timing.get("steps", 0) >= end_step


def resumable(folder: pathlib.Path) -> bool:
    """A run or program folder that train.py --resume can continue: its config and its checkpoints."""
    return (rundir.is_run_dir(folder) or rundir.is_program_dir(folder)) and rundir.checkpoints_dir(folder).exists()


def run_status(group: Group, run: Run, root: pathlib.Path) -> str:
    """'done', 'partial' (its folder or its group's program resumes) or 'new'."""
    run_dir = group.run_dir(root, run)
    if finished(run_dir, run.config.end_step):
        return DONE
    program = group.folder(root)
    if resumable(run_dir) or (group.packable and rundir.is_program_dir(program) and resumable(program)):
        return PARTIAL
    return NEW


def group_status(group: Group, root: pathlib.Path) -> str:
    """'done' when every run is, 'new' when every run is, else 'partial'."""
    statuses = {run_status(group, r, root) for r in group.runs}
    return statuses.pop() if len(statuses) == 1 else PARTIAL


@dataclasses.dataclass(frozen=True)
class Step:
    """One train.py process of a group: `runs` trained fresh into `out`, or `out` resumed."""

    runs: tuple[Run, ...]
    out: pathlib.Path
    resume: bool
    settings: dict[str, Any]

    @property
    def packed(self) -> bool:
        return len(self.runs) > 1

    def command(self, extra: Sequence[str] = ()) -> list[str]:
        """train.py's command line; a resume keeps the saved flags but the sweep's total steps."""
        if self.resume:
            args = ["--resume", str(self.out), "--total-steps", str(self.settings.get("total_steps",
                                                                                     TrainConfig().total_steps))]
        else:
            args = flags(self.settings) + ["--out", str(self.out)]
        return [sys.executable, str(TRAIN), *args, *extra]

    def describe(self) -> str:
        """'run opac2/PointGoal2', 'resume program opac2/{PointGoal2,CarGoal2}'."""
        return f"{'resume' if self.resume else 'run'} {'program ' if self.packed else ''}{Group(self.runs).name}"


def steps(group: Group, root: pathlib.Path, pack: bool = True) -> tuple[list[Run], list[Step]]:
    """The group's finished runs, and the train.py processes that finish the others: its program
    (fresh where nothing of the group is on disk and `pack`, resumed where its folder holds one), else
    each unfinished run alone."""
    done = [r for r in group.runs if finished(group.run_dir(root, r), r.config.end_step)]
    todo = [r for r in group.runs if r not in done]
    if not todo:
        return done, []
    folder = group.folder(root)
    if group.packable and rundir.is_program_dir(folder):
        saved = [t.get("env") for t in rundir.read_program(folder).get("tasks", [])]
        if sorted(saved) != sorted(group.envs):
            raise SweepError(f"{folder} holds a program of {','.join(map(str, saved))}, the sweep's group is "
                             f"{','.join(group.envs)}; move that folder away to train the group")
        resume = resumable(folder)
        return done, [Step(group.runs, folder, resume, group.program_settings(group.runs))]
    if pack and len(group.runs) > 1 and not any(group.run_dir(root, r).exists() for r in group.runs):
        return done, [Step(group.runs, folder, False, group.program_settings(group.runs))]
    return done, [Step((r,), group.run_dir(root, r), resumable(group.run_dir(root, r)), r.settings) for r in todo]
