"""Building a run's parts from its `RunPlan`: envs, the algorithm, the members' inputs and the
trainer; and rebuilding a trained run from its folder.

Shared by the training CLI (`launch.run`), `render`, the studies and the tests, so a run folder is
rebuilt exactly as it was trained.
"""

from __future__ import annotations

import pathlib
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp

from envs_mjx.env import Env
from opac2_jax import algos
from opac2_jax.algos import Algorithm
from opac2_jax.run import folder as rundir
from opac2_jax.run import plan as plan_lib
from opac2_jax.run.flags import TEST_ENVS, ConfigError
from opac2_jax.run.plan import Member, RunPlan
from opac2_jax.training.evaluation import Evaluator, PackedEvaluator
from opac2_jax.training.loop import LoopState, TaskBlock, Trainer


def make_env(name: str, physics: dict[str, Any], nworld: int = 1, episode_length: int | None = None) -> Env:
    """A Safety Gym task from envs_mjx, or the toy env of the tests.

    `nworld`: the most envs one vmapped call steps (MuJoCo Warp sizes its shared contact pool by it);
    `episode_length`: --episode-length (None: the task's own)."""
    if name in TEST_ENVS:
        if physics:
            raise ConfigError(f"--physics does not apply to {name}")
        from opac2_jax.testing.toy_env import ToyPointGoal
        env = ToyPointGoal(extra_obs=TEST_ENVS[name])
    else:
        import envs_mjx
        try:
            env = envs_mjx.make(name, nworld=nworld, **physics)
        except (ValueError, TypeError, NotImplementedError) as exc:
            raise ConfigError(str(exc).splitlines()[0])
    if episode_length is not None:
        env.episode_length = episode_length
    return env


def task_envs(plan: RunPlan, sized: bool = True) -> list[Env]:
    """One env per task of the plan, each sized for its largest vmapped call (`sized=False`: one world)."""
    return [make_env(t.env, dict(t.physics), plan.worlds_per_call(t) if sized else 1, plan.episode_length)
            for t in plan.tasks]


def member_hparams(algo: Algorithm, members: Sequence[Member]) -> list[Any]:
    """One HParams per member, from its resolved values (None: NaN, which the learner derives at init)."""
    return [algo.HParams().replace(**{k: jnp.float32(jnp.nan if v is None else v) for k, v in m.hparams.items()})
            for m in members]


def init_inputs(seeds: Sequence[int], hparams: list[Any]) -> tuple[jax.Array, Any]:
    """The [members] PRNG keys (one per member seed) and stacked HParams that `Trainer.init` takes.

    Members of different hyperparameters but the same seed share initial keys on purpose: the
    comparison between values is then paired, as separate runs with the same --seed would be."""
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    return keys, jax.tree.map(lambda *xs: jnp.stack(xs), *hparams)


def trainer(plan: RunPlan, envs: Sequence[Env], **loop_overrides: Any) -> Trainer:
    """The device loop of the plan: one task, or several tasks' blocks of members in one program; its
    networks at the plan's --matmul-precision."""
    import dataclasses

    from opac2_jax.training import precision

    spec = dataclasses.replace(plan.loop, **loop_overrides) if loop_overrides else plan.loop
    algo = precision.learner_at(algos.get(plan.algo), plan.matmul_precision)
    if not plan.packed:
        return Trainer(envs[0], algo, plan.tasks[0].algo_config, spec)
    blocks = [TaskBlock(env, len(t.members), t.algo_config, t.env) for env, t in zip(envs, plan.tasks)]
    return Trainer(blocks, algo, plan.tasks[0].algo_config, spec)


def evaluator(plan: RunPlan, trainer_: Trainer) -> Evaluator | PackedEvaluator:
    """The jitted evaluation of the plan's members, each on its own task."""
    ev = plan.evaluation
    if not plan.packed:
        return Evaluator(trainer_.env, trainer_.algo, ev.episodes, ev.q_error_horizon, ev.batch_size)
    return PackedEvaluator(trainer_.blocks, trainer_.algo, ev.episodes, ev.q_error_horizon, ev.batch_size)


def initial_state(plan: RunPlan, trainer_: Trainer) -> LoopState:
    """The members' initial state on one device (`training.sharding.init_state` places it on a mesh)."""
    algo = algos.get(plan.algo)
    return trainer_.init(*init_inputs([m.seed for m in plan.members], member_hparams(algo, plan.members)))


class Restored(NamedTuple):
    """A run rebuilt from its folder, with the state of its latest checkpoint."""

    plan: RunPlan
    record: dict[str, Any]
    envs: list[Env]
    algo: Algorithm
    members: tuple[Member, ...]
    state: LoopState


def restore_run(run_dir: pathlib.Path) -> Restored:
    """Rebuild a trained run from its folder and restore its latest checkpoint (with the replay
    buffers where it holds them); ConfigError or CheckpointError for a folder that cannot be read.
    A task folder of a packed program restores the program's checkpoint."""
    from opac2_jax.training.checkpoint import Checkpointer

    try:
        record = rundir.read_config(run_dir) if not rundir.is_program_dir(run_dir) else rundir.read_program(run_dir)
    except rundir.RunDirError as exc:
        raise ConfigError(str(exc))
    program_dir = run_dir / record["program"] if "program" in record else run_dir
    plan = plan_lib.from_run_dir(program_dir.resolve() if "program" in record else run_dir)
    envs = task_envs(plan, sized=False)
    loop = trainer(plan, envs, chunk_iterations=1)
    ckpt = Checkpointer(plan.run_dir, plan.checkpoints.keep, with_buffers=False)  # reads only
    try:
        state, _ = ckpt.restore(initial_state(plan, loop))
    finally:
        ckpt.close()
    return Restored(plan, record, envs, algos.get(plan.algo), plan.members, state)
