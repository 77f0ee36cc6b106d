"""A batch of envs stepped together, with auto-reset decided once for the whole batch.

Resetting costs a layout sample and a forward pass. A where-based auto-reset computes it on every
step for every env; here a single `lax.cond` on "did any env of the batch end" skips it on the
999 steps out of 1000 where nothing ends (all episodes have the same length and start together).
The reset itself is `envs_mjx.env.reset_ended`, the one auto-reset of envs_mjx.

Three auto-reset modes, Gymnasium's (`gymnasium.vector.AutoresetMode`), all inside the jitted step:
- `"same_step"` (the default, the trainer's): the step that ends an episode returns the next
  episode's first state; `info["final_obs"]` is the ended episode's real last observation.
- `"next_step"`: the step that ends an episode returns its last state (`done` or `truncated` set);
  the next step ignores that env's action and returns a fresh episode's first state (reward, cost,
  `done` and `truncated` 0), as Gymnasium's own vector envs do by default.
- `"disabled"`: no reset in `step`; `reset_envs` restarts the envs of a mask.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

from envs_mjx.env import Env, State, ended, reset_ended

SAME_STEP, NEXT_STEP, DISABLED = "same_step", "next_step", "disabled"
AUTORESET_MODES = (SAME_STEP, NEXT_STEP, DISABLED)
_ALL_FIELDS = ("data", "obs", "reward", "cost", "done", "truncated", "info", "metrics")


class VectorEnv:
    """`num_envs` copies of an env; `step` auto-resets ended episodes (see the module docstring)."""

    def __init__(self, env: Env, num_envs: int, autoreset_mode: str = SAME_STEP):
        if autoreset_mode not in AUTORESET_MODES:
            raise ValueError(f"unknown autoreset_mode {autoreset_mode!r}; valid: {', '.join(AUTORESET_MODES)}")
        self.env = env
        self.num_envs = num_envs
        self.autoreset_mode = autoreset_mode
        self.observation_size = env.observation_size
        self.action_size = env.action_size
        self.episode_length = env.episode_length

    def reset(self, key: jax.Array) -> tuple[State, jax.Array]:
        """Fresh episodes; also returns the per-env keys that future resets draw from."""
        k_env, k_next = jax.random.split(key)
        states = jax.vmap(self.env.reset)(jax.random.split(k_env, self.num_envs))
        return self._with_final_obs(states, states.obs), jax.random.split(k_next, self.num_envs)

    def step(self, states: State, actions: jax.Array, reset_keys: jax.Array) -> tuple[State, jax.Array]:
        """Step every env and reset as the mode says. `info["final_obs"]` is the real next observation."""
        inner = self.inner(states)
        return self.auto_reset(jax.vmap(self.env.step)(inner, actions), reset_keys, before=inner)

    @staticmethod
    def inner(states: State) -> State:
        """The states as the env's own `step` takes them (without `final_obs`)."""
        return states.replace(info={k: v for k, v in states.info.items() if k != "final_obs"})

    def auto_reset(self, stepped: State, reset_keys: jax.Array, before: Optional[State] = None
                   ) -> tuple[State, jax.Array]:
        """The second half of `step`, for callers that step these envs in a larger vmapped call.

        `before`: the states that step started from (`inner(states)`); `"next_step"` needs them."""
        if self.autoreset_mode == SAME_STEP:
            merged, reset_keys = self._reset(ended(stepped), stepped, reset_keys, ("data", "obs", "info"))
            return self._with_final_obs(merged, stepped.obs), reset_keys
        if self.autoreset_mode == NEXT_STEP:  # the envs that ended on the previous step start again
            if before is None:
                raise ValueError("auto_reset in 'next_step' mode needs before=, the states the step started from")
            merged, reset_keys = self._reset(ended(before), stepped, reset_keys, _ALL_FIELDS)
        else:
            merged = stepped
        return self._with_final_obs(merged, merged.obs), reset_keys

    def reset_envs(self, states: State, reset_keys: jax.Array, mask: jax.Array) -> tuple[State, jax.Array]:
        """Fresh episodes in the envs where `mask` (shape `(num_envs,)`) is set; the others unchanged."""
        merged, reset_keys = self._reset(mask, self.inner(states), reset_keys, _ALL_FIELDS)
        return self._with_final_obs(merged, merged.obs), reset_keys

    def _reset(self, mask: jax.Array, states: State, keys: jax.Array, fields: tuple[str, ...]):
        """`fields` of a fresh reset where `mask`; a masked env's key advances, the others keep theirs."""
        split = jax.vmap(jax.random.split)(keys)
        merged = reset_ended(mask, states, jax.vmap(self.env.reset), split[:, 0], fields)
        return merged, jnp.where(mask[:, None], split[:, 1], keys)

    @staticmethod
    def _with_final_obs(states: State, final_obs: jax.Array) -> State:
        info = dict(states.info)
        info["final_obs"] = final_obs
        return states.replace(info=info)
