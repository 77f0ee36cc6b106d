"""A 1-D point-to-goal task with a hazard, small enough to learn on a CPU in seconds.

The point starts at x0 ~ U[start_low, start_high] on the line [-1, 1] and moves by
max_speed·a per step (a ∈ [-1, 1]). The incentive of a step is −distance_scale·|g − x′|, so
every step spent away from the goal costs in proportion to the distance: the action gap stays large
under discounting, unlike a potential-based progress reward, whose action gaps shrink to (1 − γ)
of a step's progress and make a CPU-sized learning test flaky. Reaching the goal (|g − x′| ≤
goal_radius) terminates the episode when `terminate_at_goal` (after which the incentive would be ≈ 0
anyway, so the optimum is the same either way); otherwise the episode is truncated after
`episode_length` steps. A hazard interval lies between start and goal; every step that ends inside it
costs 1, so r = i − β·c makes crossing it quickly matter.

`extra_obs` appends that many more observations, cos(k·x) for k = 1, 2, ...: a variant of another
observation width, for the tests of programs that pack several tasks.

`scripted_action` (full speed toward the goal, landing exactly on it) maximises the incentive,
and crosses the hazard in the fewest steps possible up to one step of alignment, so its return is
within β of the optimum. It is the yardstick of the learning tests.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import jax
import jax.numpy as jnp

from envs_mjx.env import Env, State


class ToyPointGoal(Env):
    """1-D point, goal and hazard; obs = [x, goal − x, inside-hazard flag, cos(x), cos(2x), ...]."""

    def __init__(self, episode_length: int = 50, max_speed: float = 0.1, goal: float = 0.7,
                 hazard: tuple[float, float] = (-0.1, 0.1), start: tuple[float, float] = (-1.0, -0.6),
                 goal_radius: float = 0.05, distance_scale: float = 1.0, terminate_at_goal: bool = True,
                 extra_obs: int = 0):
        self.episode_length = episode_length
        self.max_speed = max_speed
        self.goal = goal
        self.hazard = hazard
        self.start = start
        self.goal_radius = goal_radius
        self.distance_scale = distance_scale
        self.terminate_at_goal = terminate_at_goal
        self.extra_obs = extra_obs

    @property
    def observation_size(self) -> int:
        return 3 + self.extra_obs

    @property
    def action_size(self) -> int:
        return 1

    @property
    def obs_layout(self) -> Mapping[str, slice]:
        layout = {"position": slice(0, 1), "goal_offset": slice(1, 2), "hazard": slice(2, 3)}
        if self.extra_obs:
            layout["extra"] = slice(3, 3 + self.extra_obs)
        return layout

    def _in_hazard(self, x: jax.Array) -> jax.Array:
        return jnp.logical_and(x >= self.hazard[0], x <= self.hazard[1]).astype(jnp.float32)

    def _obs(self, x: jax.Array) -> jax.Array:
        extra = [jnp.cos((k + 1) * x) for k in range(self.extra_obs)]
        return jnp.stack([x, self.goal - x, self._in_hazard(x), *extra]).astype(jnp.float32)

    def reset(self, key: jax.Array) -> State:
        """A fresh episode at a uniform start position."""
        x = jax.random.uniform(key, (), jnp.float32, self.start[0], self.start[1])
        zero = jnp.zeros((), jnp.float32)
        return State(data={"x": x}, obs=self._obs(x), reward=zero, cost=zero, done=zero, truncated=zero,
                     info={"steps": jnp.zeros((), jnp.int32)},
                     metrics={"goal_met": zero, "cost_hazards": zero})

    def step(self, state: State, action: jax.Array) -> State:
        """Move, pay −distance, charge the hazard; terminate at the goal (if asked), truncate at the limit."""
        x = state.data["x"]
        a = jnp.clip(jnp.reshape(action, ()), -1.0, 1.0)
        x_new = jnp.clip(x + self.max_speed * a, -1.0, 1.0)
        d_new = jnp.abs(self.goal - x_new)
        reached = (d_new <= self.goal_radius).astype(jnp.float32)
        incentive = -self.distance_scale * d_new
        cost = self._in_hazard(x_new)
        steps = state.info["steps"] + 1
        done = reached if self.terminate_at_goal else jnp.zeros((), jnp.float32)
        truncated = jnp.logical_and(steps >= self.episode_length, done == 0).astype(jnp.float32)
        return state.replace(
            data={"x": x_new}, obs=self._obs(x_new), reward=incentive.astype(jnp.float32), cost=cost,
            done=done, truncated=truncated, info={**state.info, "steps": steps},
            metrics={"goal_met": reached, "cost_hazards": cost})

    def scripted_action(self, obs: jax.Array) -> jax.Array:
        """Full speed toward the goal, landing exactly on it: the yardstick policy."""
        return jnp.clip(obs[..., 1:2] / self.max_speed, -1.0, 1.0)


# The hyperparameters that learn this task in a CPU budget (the learning tests and
# studies.trainer.num_envs_study). The paper's (lr 1e-4, γ 0.99) need far more updates; α starts at 0.1
# because with α = 1 the entropy term dominates these ~1-per-step rewards for too long.
TOY_BETA = 0.1


def toy_hparams(algo: Any) -> Any:
    """`algo.HParams` at the toy task's fast settings: lr 1e-3, γ 0.95, β 0.1 and α₀ 0.1 where α exists."""
    base = dict(lr=1e-3, beta=TOY_BETA, gamma=0.95)
    if "init_log_alpha" in algo.HParams.__dataclass_fields__:
        base["init_log_alpha"] = math.log(0.1)
    return algo.HParams(**base)
