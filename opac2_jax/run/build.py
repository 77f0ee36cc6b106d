"""Building a run's parts from a TrainConfig: env, algorithm, members, loop spec and trainer.

Shared by the training CLI (`runner.run`), `render` and the tests, so a run directory is rebuilt
exactly as it was trained.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from envs_mjx.env import Env
from opac2_jax import algos
from opac2_jax.algos import paper_defaults
from opac2_jax.run import flags as cfg_lib
from opac2_jax.run import folder as rundir
from opac2_jax.algos import Algorithm
from opac2_jax.run.flags import ConfigError, TrainConfig
from opac2_jax.training import eval_lanes
from opac2_jax.training.loop import LoopSpec, LoopState, Trainer


def make_env(name: str, physics: dict[str, Any], nworld: int = 1) -> Env:
    """A Safety Gym task from envs_mjx, or the toy env of the tests.

    `nworld`: the most envs one vmapped call steps (MuJoCo Warp sizes its shared contact pool by it)."""
    if name in cfg_lib.TEST_ENVS:
        if physics:
            raise ConfigError(f"--physics does not apply to {name}")
        from opac2_jax.testing.toy_env import ToyPointGoal
        return ToyPointGoal()
    import envs_mjx
    try:
        return envs_mjx.make(name, nworld=nworld, **physics)
    except (ValueError, TypeError, NotImplementedError) as exc:
        raise ConfigError(str(exc).splitlines()[0])


def worlds_per_call(cfg: TrainConfig, num_members: int) -> int:
    """Envs stepped by the largest vmapped call of a run: the training chunk's, members x (num_envs
    plus 2 x eval_episodes per evaluation slot: the evaluation episodes ride along in the same call),
    or a standalone `Evaluator`'s (members x 2 x eval_episodes)."""
    lanes = 2 * cfg.eval_episodes
    return num_members * max(cfg.num_envs + eval_slots(cfg) * lanes, lanes)


def episode_length(name: str) -> int:
    """Steps of an episode of the env `name` (before building it: the loop's shape depends on it)."""
    if name in cfg_lib.TEST_ENVS:
        from opac2_jax.testing.toy_env import ToyPointGoal
        return ToyPointGoal().episode_length
    return Env.episode_length


def eval_slots(cfg: TrainConfig) -> int:
    """Evaluations in flight at once (`eval_lanes.slot_count`); 0 when evaluation is off."""
    return eval_lanes.slot_count(episode_length(cfg.env), cfg.num_envs, cfg.eval_every, cfg.chunk_iterations)


def build_members(cfg: TrainConfig) -> list[dict[str, Any]]:
    """Members = hyperparameter combinations × seeds, combinations outermost."""
    members = []
    for combo in cfg.members_per_seed():
        for s in range(cfg.num_seeds):
            seed = cfg.seed + s
            label = " ".join([f"seed={seed}"] + [f"{k}={v:g}" for k, v in sorted(combo.items())])
            members.append({"index": len(members), "seed": seed, "label": label, "overrides": combo})
    return members


def build_algorithm(cfg: TrainConfig) -> tuple[Algorithm, Any, list[dict[str, Any]], list[Any]]:
    """The algorithm, its static Config, the members and one HParams per member.

    Each member dict gains "hparams": its resolved values (None where a NaN means "derived at
    init", e.g. a target entropy of -|A|)."""
    algo = algos.get(cfg.algo)
    static: dict[str, Any] = {"batch_size": cfg.batch_size}
    static.update({k: getattr(cfg, k) for k in algo.options if getattr(cfg, k) is not None})
    if cfg.algo == "opac2" and cfg.variant != "original_sac":  # original SAC keeps its own state-dependent σ
        static["state_dependent_std"] = paper_defaults.opac2_state_dependent_std(cfg.env)
    algo_config = algo.Config(**{k: v for k, v in static.items() if k in algo.config_fields()})
    base = {"lr": paper_defaults.learning_rate(cfg.env), "beta": paper_defaults.BETA[cfg.env]}
    members = build_members(cfg)
    hparams = []
    for m in members:
        values = {**base, **m["overrides"]}
        unknown = [k for k in values if k not in algo.hparam_fields()]
        if unknown:
            raise ConfigError(f"{cfg.algo} has no hyperparameter {unknown[0]!r}")
        hp = algo.HParams().replace(**{k: jnp.float32(v) for k, v in values.items()})
        m["hparams"] = {f.name: (None if math.isnan(float(getattr(hp, f.name))) else float(getattr(hp, f.name)))
                        for f in dataclasses.fields(hp)}
        hparams.append(hp)
    return algo, algo_config, members, hparams


def loop_spec(cfg: TrainConfig, **overrides: Any) -> LoopSpec:
    """The loop's static shape for `cfg`: chunks of chunk_steps // num_envs iterations, every
    round(1 / val_fraction)-th iteration to the validation buffer, `eval_slots(cfg)` evaluations
    in flight; `overrides` replace fields."""
    spec = LoopSpec(num_envs=cfg.num_envs, utd=cfg.utd, batch_size=cfg.batch_size, buffer_size=cfg.buffer_size,
                    val_buffer_size=cfg.val_buffer_size,
                    val_every=cfg.val_every, initial_steps=cfg.initial_steps, update_after=cfg.update_after,
                    chunk_iterations=cfg.chunk_iterations, reset_every=cfg.reset_every,
                    eval_slots=eval_slots(cfg), eval_episodes=cfg.eval_episodes,
                    q_error_horizon=cfg.q_error_horizon)
    return dataclasses.replace(spec, **overrides)


def init_inputs(members: list[dict[str, Any]], hparams: list[Any]) -> tuple[jax.Array, Any]:
    """The [members] PRNG keys (one per member seed) and stacked HParams that `Trainer.init` takes.

    Members of different hyperparameters but the same seed share initial keys on purpose: the
    comparison between values is then paired, as separate runs with the same --seed would be."""
    keys = jnp.stack([jax.random.PRNGKey(m["seed"]) for m in members])
    return keys, jax.tree.map(lambda *xs: jnp.stack(xs), *hparams)


class Restored(NamedTuple):
    """A run rebuilt from its directory, with the state of its latest checkpoint."""

    cfg: TrainConfig
    record: dict[str, Any]
    env: Env
    algo: Algorithm
    members: list[dict[str, Any]]
    state: LoopState


def restore_run(run_dir: pathlib.Path) -> Restored:
    """Rebuild a trained run from config.json and restore its latest checkpoint (with the replay
    buffers where it holds them); ConfigError or CheckpointError for a directory that cannot be read."""
    from opac2_jax.training.checkpoint import Checkpointer

    try:
        record = rundir.read_config(run_dir)
        cfg = cfg_lib.config_from_json(record["train_config"])
    except (rundir.RunDirError, KeyError, TypeError) as exc:
        raise ConfigError(f"{run_dir}: config.json cannot be read ({exc})")
    algo, algo_config, members, hparams = build_algorithm(cfg)
    env = make_env(cfg.env, cfg_lib.physics_options(cfg.physics))
    trainer = Trainer(env, algo, algo_config, loop_spec(cfg, chunk_iterations=1))
    template = trainer.init(*init_inputs(members, hparams))
    ckpt = Checkpointer(run_dir, cfg.keep_checkpoints, with_buffers=False)  # reads only
    try:
        state, _ = ckpt.restore(template)
    finally:
        ckpt.close()
    return Restored(cfg, record, env, algo, members, state)
