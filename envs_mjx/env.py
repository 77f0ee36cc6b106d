"""The functional environment interface shared by every task (and by the trainer's toy env).

An env is a stateless object holding static configuration; all episode state lives in `State`, a
pytree, so `reset` and `step` jit, vmap and shard like any other pure function.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class State:
    """One env's state after a reset or a step.

    `reward` is the incentive only (the learner applies r = i - beta * c); `cost` is Safety Gym's 0/1
    indicator. `done` is termination and `truncated` is the time limit: they are never merged.
    `info` holds what the next step needs (task state, RNG key, step count); `metrics` holds what is
    only reported (goal_met, each raw cost term).
    """

    data: Any
    obs: jax.Array
    reward: jax.Array
    cost: jax.Array
    done: jax.Array
    truncated: jax.Array
    info: dict[str, Any] = struct.field(default_factory=dict)
    metrics: dict[str, Any] = struct.field(default_factory=dict)


class Env:
    """Base class: subclasses set the sizes and implement `reset` and `step`."""

    episode_length: int = 1000

    @property
    def observation_size(self) -> int:
        raise NotImplementedError

    @property
    def action_size(self) -> int:
        raise NotImplementedError

    @property
    def obs_layout(self) -> Mapping[str, slice]:
        """Named slices of the flat observation, in the order they appear."""
        return {"obs": slice(0, self.observation_size)}

    def reset(self, key: jax.Array) -> State:
        raise NotImplementedError

    def step(self, state: State, action: jax.Array) -> State:
        raise NotImplementedError


def ended(state: Any) -> jax.Array:
    """Where an episode ended on the step that made `state`: termination or the time limit."""
    return jnp.logical_or(state.done > 0, state.truncated > 0)


def select(mask: jax.Array, new: Any, old: Any) -> Any:
    """Per-env choice between two pytrees whose leaves lead with `mask`'s shape (`()` for one env)."""
    def pick(n, o):
        return jnp.where(jnp.reshape(mask, mask.shape + (1,) * (jnp.ndim(o) - mask.ndim)), n, o)
    return jax.tree.map(pick, new, old)


def reset_ended(mask: jax.Array, state: Any, reset: Callable[[jax.Array], Any], keys: jax.Array,
                fields: Sequence[str]) -> Any:
    """The auto-reset of envs_mjx: `state` with `fields` taken from `reset(keys)` where `mask` is set.

    `state` is any dataclass with `replace` (an envs_mjx `State`, a Playground `State`), one env's
    (`mask` of shape `()`) or a batch's (`mask` of shape `(B,)`, `reset` batched). The reset is
    computed only when some env ended: a `lax.cond`, which under `vmap` becomes a select and always
    computes it. `AutoReset`, `envs_mjx.vector.VectorEnv` (and through it the Gymnasium adapter) and
    `envs_mjx.playground.FreshLayoutReset` all reset this way; each keeps its own reset keys."""
    def fresh(s):
        new = reset(keys)
        return s.replace(**{f: select(mask, getattr(new, f), getattr(s, f)) for f in fields})
    return jax.lax.cond(jnp.any(mask), fresh, lambda s: s, state)


class AutoReset(Env):
    """One env that resets its ended episodes in place, inside jit (vmap it for a batch).

    The returned state carries the new episode's first observation in `obs`, and the ended
    episode's real last observation in `info["final_obs"]` (equal to `obs` when nothing ended), so
    a learner can bootstrap from it. `reward`, `cost`, `done`, `truncated` and `metrics` describe
    the step that was taken, not the reset.
    """

    def __init__(self, env: Env):
        self.env = env
        self.episode_length = env.episode_length

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def obs_layout(self) -> Mapping[str, slice]:
        return self.env.obs_layout

    def reset(self, key: jax.Array) -> State:
        state = self.env.reset(key)
        info = dict(state.info)
        info["final_obs"] = state.obs
        info["reset_key"] = jax.random.fold_in(key, 1)
        return state.replace(info=info)

    def step(self, state: State, action: jax.Array) -> State:
        reset_key = state.info["reset_key"]
        inner = state.replace(info={k: v for k, v in state.info.items() if k not in ("final_obs", "reset_key")})
        stepped = self.env.step(inner, action)
        key, next_key = jax.random.split(reset_key)
        merged = reset_ended(ended(stepped), stepped, self.env.reset, key, ("data", "obs", "info"))
        info = dict(merged.info)
        info["final_obs"] = stepped.obs
        info["reset_key"] = next_key
        return merged.replace(info=info)
