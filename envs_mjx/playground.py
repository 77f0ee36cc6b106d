"""The tasks as MuJoCo Playground envs, so Playground's wrappers and Brax's trainers run on them.

    env = PlaygroundEnv(envs_mjx.make("PointGoal2"))
    train_env = envs_mjx.playground.wrap_for_brax_training(env, episode_length=1000)

Needs the `playground` extra. The whole envs_mjx `State` (physics and task state together) is the
Playground state's `data`, so an auto-reset that replaces only `data` and `obs` starts a consistent
episode. `reward` is the incentive; the 0/1 cost, each cost term and `goal_met` are in `metrics`;
`done` is termination only and the 1000-step time limit is `info["truncation"]` (and
`info["time_out"]`, for PPO's `bootstrap_on_timeout`).

`wrap_for_brax_training` replaces Playground's: its auto-reset draws a fresh layout for every
episode, as Safety Gym does (Playground's default restarts each env from its own first state forever)
and keeps `info["truncation"]` at 1 on the step that hits the time limit (Playground 0.2's
`full_reset=True` resets `info` with the episode, so time limits look like terminations).
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.wrappers import training as brax_training
from mujoco import mjx
from mujoco_playground import MjxEnv, State, render_array, wrapper

from envs_mjx.env import Env, reset_ended
from envs_mjx.env import State as EnvState


def _device_put_replicated(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """One copy of every leaf per device, stacked on a new leading axis (what pmap takes)."""
    sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), ("d",)),
                                          jax.sharding.PartitionSpec("d"))
    return jax.tree.map(lambda x: jax.device_put(jnp.stack([jnp.asarray(x)] * len(devices)), sharding), tree)


if not hasattr(jax, "device_put_replicated"):  # removed in JAX 0.10; Brax 0.14's trainers still call it
    jax.device_put_replicated = _device_put_replicated


def _metrics(inner: EnvState) -> dict[str, jax.Array]:
    return {"cost": inner.cost, **inner.metrics}


def _time_limit_info(inner: EnvState) -> dict[str, jax.Array]:
    """The wrapper's EpisodeWrapper rewrites `truncation` with its own count, equal at 1000 steps."""
    time_out = inner.truncated * (1.0 - inner.done)
    return {"truncation": time_out, "time_out": time_out}


class PlaygroundEnv(MjxEnv):
    """An envs_mjx env behind Playground's `MjxEnv` interface; `data` holds the envs_mjx `State`."""

    def __init__(self, env: Env):  # MjxEnv.__init__ only stores a config this env does not have
        self.env = env
        self.episode_length = env.episode_length

    def reset(self, rng: jax.Array) -> State:
        """A fresh episode; by default Playground's auto-reset restarts every later one of this env from it."""
        inner = self.env.reset(rng)
        return State(data=inner, obs=inner.obs, reward=inner.reward, done=inner.done,
                     metrics=_metrics(inner), info=_time_limit_info(inner))

    def step(self, state: State, action: jax.Array) -> State:
        """One env step; cost and time limit are reported in the places Brax reads them from."""
        inner = self.env.step(state.data, action)
        # The wrappers add keys of their own to info and metrics (steps, eval reward, ...): kept.
        info = {**state.info, **_time_limit_info(inner)}
        metrics = {**state.metrics, **_metrics(inner)}
        return State(data=inner, obs=inner.obs, reward=inner.reward, done=inner.done, metrics=metrics, info=info)

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def observation_size(self) -> int:  # MjxEnv's default would trace a reset to find it
        return self.env.observation_size

    @property
    def dt(self) -> float:
        return float(self.env.robot.control_dt)

    @property
    def sim_dt(self) -> float:
        return float(self.env.physics.timestep)

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.env.mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self.env.model

    @property
    def xml_path(self) -> str:
        raise NotImplementedError("the scene is built in code (envs_mjx.scene); use mj_model")

    def render(self, trajectory: list[State], height: int = 240, width: int = 320,
               camera: Optional[str] = None, scene_option: Optional[mujoco.MjvOption] = None,
               modify_scene_fns: Optional[Sequence[Callable[[mujoco.MjvScene], None]]] = None,
               ) -> Sequence[np.ndarray]:
        """Playground's renderer, given the physics part of each state."""
        physics = [s.replace(data=s.data.data) for s in trajectory]
        return render_array(self.mj_model, physics, height, width, camera, scene_option=scene_option,
                            modify_scene_fns=modify_scene_fns)

    def __getattr__(self, name: str) -> Any:  # obs_layout, task, physics, ... of the wrapped env
        if name in ("env", "__setstate__"):
            raise AttributeError(name)
        return getattr(self.env, name)


_RESET_KEY = "FreshLayoutReset_rng"


class FreshLayoutReset(wrapper.Wrapper):
    """Auto-reset of a batch: ended envs restart from a fresh `reset` of the unbatched env.

    Only `data` and `obs` are replaced, so what the wrappers below keep in `info` (Brax's step count,
    `truncation`, the episode metrics) describes the step that ended the episode. The resets are
    computed only on steps where some env of the batch ended (`envs_mjx.env.reset_ended`, the
    vector env's auto-reset)."""

    def __init__(self, env: Any, batched_reset: Callable[[jax.Array], State]):
        super().__init__(env)
        self._batched_reset = batched_reset

    def reset(self, rng: jax.Array) -> State:
        keys = jax.vmap(jax.random.split)(rng)
        state = self.env.reset(keys[:, 1])
        state.info[_RESET_KEY] = keys[:, 0]
        return state

    def step(self, state: State, action: jax.Array) -> State:
        if "steps" in state.info:  # Brax's EpisodeWrapper counts from 0 again after an ended episode
            state.info.update(steps=jnp.where(state.done, jnp.zeros_like(state.info["steps"]), state.info["steps"]))
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)
        keys = jax.vmap(jax.random.split)(state.info[_RESET_KEY])
        state = reset_ended(state.done > 0, state, self._batched_reset, keys[:, 1], ("data", "obs"))
        state.info[_RESET_KEY] = keys[:, 0]
        return state


def wrap_for_brax_training(env: MjxEnv, episode_length: int = 1000, action_repeat: int = 1,
                           randomization_fn: Optional[Callable] = None) -> wrapper.Wrapper:
    """Brax's vmap and episode wrappers under `FreshLayoutReset`: the `wrap_env_fn` for Brax's trainers."""
    if randomization_fn is not None:
        raise ValueError("randomization_fn is not supported: envs_mjx envs do not read Playground's mjx_model")
    batched = brax_training.VmapWrapper(env)
    return FreshLayoutReset(brax_training.EpisodeWrapper(batched, episode_length, action_repeat), batched.reset)
