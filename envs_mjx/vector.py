"""A batch of envs stepped together, with auto-reset decided once for the whole batch.

Resetting costs a layout sample and a forward pass. A where-based auto-reset computes it on every
step for every env; here a single `lax.cond` on "did any env of the batch end" skips it on the
999 steps out of 1000 where nothing ends (all episodes have the same length and start together).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs_mjx.env import Env, State


def _select(mask: jax.Array, new, old):
    """Per-env choice between two batched pytrees."""
    def pick(n, o):
        return jnp.where(jnp.reshape(mask, mask.shape + (1,) * (n.ndim - 1)), n, o)
    return jax.tree.map(pick, new, old)


class VectorEnv:
    """`num_envs` copies of an env; `step` auto-resets ended episodes and keeps their last obs."""

    def __init__(self, env: Env, num_envs: int):
        self.env = env
        self.num_envs = num_envs
        self.observation_size = env.observation_size
        self.action_size = env.action_size
        self.episode_length = env.episode_length

    def reset(self, key: jax.Array) -> tuple[State, jax.Array]:
        """Fresh episodes; also returns the per-env keys that future resets draw from."""
        k_env, k_next = jax.random.split(key)
        states = jax.vmap(self.env.reset)(jax.random.split(k_env, self.num_envs))
        return self._with_final_obs(states, states.obs), jax.random.split(k_next, self.num_envs)

    def step(self, states: State, actions: jax.Array, reset_keys: jax.Array) -> tuple[State, jax.Array]:
        """Step every env; ended ones restart. `info["final_obs"]` is the real next observation."""
        return self.auto_reset(jax.vmap(self.env.step)(self.inner(states), actions), reset_keys)

    @staticmethod
    def inner(states: State) -> State:
        """The states as the env's own `step` takes them (without `final_obs`)."""
        return states.replace(info={k: v for k, v in states.info.items() if k != "final_obs"})

    def auto_reset(self, stepped: State, reset_keys: jax.Array) -> tuple[State, jax.Array]:
        """The second half of `step`, for callers that step these envs in a larger vmapped call."""
        ended = jnp.logical_or(stepped.done > 0, stepped.truncated > 0)

        def do_reset(args):
            st, keys = args
            split = jax.vmap(jax.random.split)(keys)
            fresh = jax.vmap(self.env.reset)(split[:, 0])
            merged = st.replace(
                data=_select(ended, fresh.data, st.data),
                obs=_select(ended, fresh.obs, st.obs),
                info=_select(ended, fresh.info, st.info),
            )
            return merged, jnp.where(ended[:, None], split[:, 1], keys)

        merged, reset_keys = jax.lax.cond(jnp.any(ended), do_reset, lambda a: a, (stepped, reset_keys))
        return self._with_final_obs(merged, stepped.obs), reset_keys

    @staticmethod
    def _with_final_obs(states: State, final_obs: jax.Array) -> State:
        info = dict(states.info)
        info["final_obs"] = final_obs
        return states.replace(info=info)
