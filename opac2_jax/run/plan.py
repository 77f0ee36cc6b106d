"""The one resolved plan between the command line and the device.

`resolve(flags)` turns parsed flags (or a resumed run's saved config, or a sweep row) into a frozen
`RunPlan`: the algorithm and its config per task, the members as typed records that carry their
task, the loop, evaluation and checkpoint specs, the physics and the run folders. The checks are
`opac2_jax.run.checks`'s, the folders `opac2_jax.run.preflight`'s, each made once; train.py
resolves flags it has checked (`resolve_checked`). Nothing below the plan reads `TrainConfig`.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from types import MappingProxyType
from typing import Any, Mapping

from opac2_jax.run import checks, notes
from opac2_jax.run import folder as rundir
from opac2_jax.run.flags import TEST_ENVS, ConfigError, TrainConfig, config_from_json, config_to_json
# The folders' choice and check, and --resume's merge, under their old names here.
from opac2_jax.run.preflight import check_folder, program_dir, task_dirs  # noqa: F401
from opac2_jax.run.resume import RESUMABLE, merge as merge_resume  # noqa: F401


@dataclasses.dataclass(frozen=True)
class Member:
    """One vmapped learner: a task, a seed and one value of each hyperparameter."""

    index: int  # position on the program's member axis
    task: str
    local: int  # its index in its task's run folder (members/<local>/)
    seed: int
    label: str
    overrides: Mapping[str, float]  # the comma-list values it takes
    hparams: Mapping[str, float | None]  # every resolved value (None: derived at init, e.g. -|A|)

    def record(self) -> dict[str, Any]:
        """Its entry in config.json's "members" (the run-folder format, docs/CONTRACTS.md §3)."""
        return {"index": self.local, "seed": self.seed, "label": self.label, "overrides": dict(self.overrides),
                "hparams": dict(self.hparams)}


@dataclasses.dataclass(frozen=True)
class TaskPlan:
    """One task of the program: its env, physics, algorithm config, members and run folder."""

    env: str
    physics: Mapping[str, Any]
    algo_config: Any
    members: tuple[Member, ...]
    run_dir: pathlib.Path
    flags: Mapping[str, Any]  # config.json's "train_config": the run's flags as a single-task run of it


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """When and how members are evaluated (0: never, but for none)."""

    every: int
    episodes: int
    q_error_horizon: int
    batch_size: int
    mode: str = "separate"  # lanes, separate, or auto until `for_backend` decides it

    @property
    def lanes(self) -> bool:
        """Whether the episodes are played inside the training iterations (`training.eval_lanes`)."""
        return self.mode == "lanes" and self.every > 0


@dataclasses.dataclass(frozen=True)
class CheckpointSpec:
    every: int  # env steps per member between checkpoints (0: none)
    keep: int
    buffers: bool


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """Everything a run does, resolved: what train.py's flags mean for the device and the folder."""

    algo: str
    tasks: tuple[TaskPlan, ...]
    loop: Any  # training.loop.LoopSpec
    evaluation: EvalSpec
    checkpoints: CheckpointSpec
    run_dir: pathlib.Path  # the program's folder: the task's own for one task, the tasks' parent for several
    resume: bool
    overwrite: bool
    seed: int
    end_step: int  # --total-steps rounded up to whole iterations
    chunk_steps: int  # env steps per member between two records
    devices: str
    distributed: str
    matmul_precision: str  # --matmul-precision's name (training.precision resolves it)
    compile_cache: str  # --compile-cache (training.compile_cache chooses the folder)
    episode_length: int | None  # --episode-length (None: each task's own)
    progress: bool
    tensorboard: bool
    drop_diverged: bool
    first_chunk_timeout: float
    flags: Mapping[str, Any]  # the resolved flags of the whole program, as config.json stores them
    notes: tuple[str, ...]  # start-up notes for a fresh run (a resume recomputes them at its step)

    @property
    def members(self) -> tuple[Member, ...]:
        """All members in program order: the tasks' blocks one after another."""
        return tuple(m for t in self.tasks for m in t.members)

    @property
    def packed(self) -> bool:
        return len(self.tasks) > 1

    @property
    def num_envs(self) -> int:
        return self.loop.num_envs

    def worlds_per_call(self, task: TaskPlan) -> int:
        """Envs stepped by a task's largest vmapped call: its training block, members × (num_envs plus
        2 × eval_episodes per evaluation slot, the lanes stepped in the same call), or a separate
        evaluation (members × 2 × eval_episodes, stochastic and mean-action side by side)."""
        lanes = 2 * self.evaluation.episodes
        return len(task.members) * max(self.loop.num_envs + self.loop.eval_slots * lanes, lanes)

    def notes_at(self, step: int) -> list[str]:
        """The start-up notes of a run that starts at `step` (a resume's checkpoint)."""
        return notes.adjustments(config_from_json(dict(self.flags)), step)


def _frozen(d: Mapping[str, Any]) -> Mapping[str, Any]:
    return MappingProxyType(dict(d))


def plain_flags(cli: TrainConfig) -> TrainConfig:
    """The flags a command line runs (the saved ones for --resume), checked as far as no registry is
    needed (`checks.command_line`), without importing JAX."""
    return checks.command_line(cli)


def checked_flags(cli: TrainConfig) -> TrainConfig:
    """The flags a command line runs (the saved ones for --resume), every value within its domain."""
    cfg = plain_flags(cli)
    checks.against_registries(cfg)
    return cfg


def _members(cfg: TrainConfig, task: str, first: int, algo: Any, base: Mapping[str, float]) -> tuple[Member, ...]:
    """A task's members: hyperparameter combinations × seeds, combinations outermost."""
    import numpy as np  # not jax.numpy: a device array would start the backend before jax.distributed joins

    out = []
    for combo in cfg.members_per_seed():
        values = {**base, **combo}
        unknown = [k for k in values if k not in algo.hparam_fields()]
        if unknown:
            raise ConfigError(f"{cfg.algo} has no hyperparameter {unknown[0]!r}")
        hp = algo.HParams().replace(**{k: np.float32(v) for k, v in values.items()})
        resolved = {f.name: (None if math.isnan(float(getattr(hp, f.name))) else float(getattr(hp, f.name)))
                    for f in dataclasses.fields(hp)}
        for s in range(cfg.num_seeds):
            seed = cfg.seed + s
            label = " ".join([f"seed={seed}"] + [f"{k}={v:g}" for k, v in sorted(combo.items())])
            out.append(Member(index=first + len(out), task=task, local=len(out), seed=seed, label=label,
                              overrides=_frozen(combo), hparams=_frozen(resolved)))
    return tuple(out)


def _algo_config(cfg: TrainConfig, task: str, algo: Any) -> Any:
    """The learner's static config for `task`: train.py's switches and the paper's per-env choices."""
    from opac2_jax.algos import paper_defaults

    static: dict[str, Any] = {"batch_size": cfg.batch_size}
    static.update({k: getattr(cfg, k) for k in algo.options if getattr(cfg, k) is not None})
    if cfg.algo == "opac2" and cfg.variant != "original_sac":  # original SAC keeps its own state-dependent σ
        static["state_dependent_std"] = paper_defaults.opac2_state_dependent_std(task)
    return algo.Config(**{k: v for k, v in static.items() if k in algo.config_fields()})


def episode_length(name: str, override: int | None = None) -> int:
    """Steps of an episode of task `name` (`override`: --episode-length), before any env is built
    (the loop's shape depends on it)."""
    if override is not None:
        return override
    if name in TEST_ENVS:
        from opac2_jax.testing.toy_env import ToyPointGoal
        return ToyPointGoal().episode_length
    from envs_mjx.env import Env
    return Env.episode_length


def eval_slots(cfg: TrainConfig) -> int:
    """Evaluations in flight at once with --eval-mode lanes (`eval_lanes.slot_count`); 0 otherwise."""
    from opac2_jax.training import eval_lanes

    if cfg.eval_mode != "lanes":
        return 0
    length = max(episode_length(name, cfg.episode_length) for name in cfg.task_names())
    return eval_lanes.slot_count(length, cfg.num_envs, cfg.eval_every, cfg.chunk_iterations)


def loop_spec(cfg: TrainConfig, **overrides: Any) -> Any:
    """The loop's static shape for `cfg`: chunks of chunk_steps // num_envs iterations, every
    round(1 / val_fraction)-th iteration to the validation buffer, `eval_slots(cfg)` evaluations in
    flight; `overrides` replace fields."""
    from opac2_jax.training.loop import LoopSpec

    spec = LoopSpec(num_envs=cfg.num_envs, utd=cfg.utd, batch_size=cfg.batch_size, buffer_size=cfg.buffer_size,
                    val_buffer_size=cfg.val_buffer_size, val_every=cfg.val_every, initial_steps=cfg.initial_steps,
                    update_after=cfg.update_after, chunk_iterations=cfg.chunk_iterations,
                    reset_every=cfg.reset_every, eval_slots=eval_slots(cfg), eval_episodes=cfg.eval_episodes,
                    q_error_horizon=cfg.q_error_horizon)
    return dataclasses.replace(spec, **overrides)


def for_backend(plan: RunPlan, backend: str) -> RunPlan:
    """The plan with --eval-mode auto decided for the JAX backend `backend` by the table of
    `training.backend_defaults`. The decided mode is what config.json records."""
    from opac2_jax.training import backend_defaults

    if plan.evaluation.mode != "auto":
        return plan
    mode = backend_defaults.eval_mode(backend)
    cfg = dataclasses.replace(config_from_json(dict(plan.flags)), eval_mode=mode)
    tasks = tuple(dataclasses.replace(t, flags=_frozen({**t.flags, "eval_mode": mode})) for t in plan.tasks)
    return dataclasses.replace(plan, tasks=tasks, loop=dataclasses.replace(plan.loop, eval_slots=eval_slots(cfg)),
                               evaluation=dataclasses.replace(plan.evaluation, mode=mode),
                               flags=_frozen({**plan.flags, "eval_mode": mode}))


def resolve(cli: TrainConfig, check_run_dir: bool = True, program: pathlib.Path | None = None) -> RunPlan:
    """The plan of a command line (the saved run's for --resume); ConfigError before anything is
    built or written. `check_run_dir=False` skips the folder checks (rebuilding a trained run, or a
    folder train.py checked and locked already); `program`: the program folder chosen already."""
    cfg = checks.command_line(cli)
    physics = checks.against_registries(cfg)
    folder = program or program_dir(cfg)
    if check_run_dir:
        check_folder(folder, cfg.resume is not None, cfg.overwrite)
    return resolve_checked(cfg, physics, folder)


def resolve_checked(cfg: TrainConfig, physics: Mapping[str, Any], program: pathlib.Path) -> RunPlan:
    """The plan of flags both passes of `checks` accepted (`physics`: the --physics options they
    parsed), in the program folder `program`; refuses nothing but a hyperparameter the learner lacks."""
    from opac2_jax import algos
    from opac2_jax.algos import paper_defaults

    names = cfg.task_names()
    algo = algos.get(cfg.algo)
    flags = config_to_json(dataclasses.replace(cfg, resume=None))
    tasks = []
    for name, run_dir in zip(names, task_dirs(cfg, program)):
        base = {"lr": paper_defaults.learning_rate(name), "beta": paper_defaults.BETA[name]}
        first = sum(len(t.members) for t in tasks)
        own = {"env": name, "out": flags["out"] if len(names) == 1 else str(run_dir)}  # as a run of it alone
        tasks.append(TaskPlan(env=name, physics=_frozen(physics), algo_config=_algo_config(cfg, name, algo),
                              members=_members(cfg, name, first, algo, base), run_dir=run_dir,
                              flags=_frozen({**flags, **own})))
    return RunPlan(
        algo=cfg.algo, tasks=tuple(tasks), loop=loop_spec(cfg),
        evaluation=EvalSpec(cfg.eval_every, cfg.eval_episodes, cfg.q_error_horizon, cfg.batch_size, cfg.eval_mode),
        checkpoints=CheckpointSpec(cfg.checkpoint_every, cfg.keep_checkpoints, cfg.buffer_checkpoint),
        run_dir=program, resume=cfg.resume is not None, overwrite=cfg.overwrite, seed=cfg.seed,
        end_step=cfg.end_step, chunk_steps=cfg.chunk_iterations * cfg.num_envs, devices=cfg.devices,
        distributed=cfg.distributed, matmul_precision=cfg.matmul_precision,
        compile_cache=cfg.compile_cache, episode_length=cfg.episode_length, progress=cfg.progress,
        tensorboard=cfg.tensorboard, drop_diverged=cfg.drop_diverged, first_chunk_timeout=cfg.first_chunk_timeout,
        flags=_frozen(flags), notes=tuple(notes.adjustments(cfg, 0)))


def from_run_dir(run_dir: pathlib.Path) -> RunPlan:
    """The plan a trained run folder was made with (config.json's flags, its folder as --out)."""
    try:
        record = rundir.read_program(run_dir) if rundir.is_program_dir(run_dir) else rundir.read_config(run_dir)
        cfg = config_from_json(record["train_config"])
    except (rundir.RunDirError, KeyError, TypeError) as exc:
        raise ConfigError(f"{run_dir}: config.json cannot be read ({exc})")
    return resolve(dataclasses.replace(cfg, out=run_dir, resume=None, overwrite=False), check_run_dir=False)
