"""A minimal, self-contained, scan-based trainer for tests on small jittable envs.

It is deliberately simpler than `opac2_jax.training.loop` (no validation buffer, no chunks, no logging): the
algorithm tests must not depend on the main loop, and a bug in either shows up as a disagreement.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any, Callable

import jax
import jax.numpy as jnp

from envs_mjx.env import AutoReset, Env
from opac2_jax import buffer as buffer_lib


def make_train(algo: ModuleType, env: Env, config: Any, *, num_envs: int = 4, random_iterations: int = 50,
               iterations: int = 500, utd: int = 1, batch_size: int = 128,
               capacity: int = 20_000) -> Callable[[jax.Array, Any], tuple[Any, dict]]:
    """A jitted `train(key, hparams) -> (train_state, per-iteration metrics)`.

    `random_iterations` iterations of uniform actions fill the buffer first (no updates), then
    `iterations` iterations each step `num_envs` envs and run `num_envs × utd` updates.
    """
    venv = AutoReset(env)
    obs_size, act_size = env.observation_size, env.action_size
    n_updates = num_envs * utd

    def step_envs(states, actions, buf):
        nxt = jax.vmap(venv.step)(states, actions)
        tr = buffer_lib.Transition(obs=states.obs, action=actions, incentive=nxt.reward, cost=nxt.cost,
                                   next_obs=nxt.info["final_obs"], terminated=nxt.done, truncated=nxt.truncated)
        return nxt, buffer_lib.add(buf, tr)

    def train(key: jax.Array, hparams: Any):
        k_init, k_env, k_rand, k_loop = jax.random.split(key, 4)
        ts = algo.init(k_init, obs_size, act_size, config, hparams)
        states = jax.vmap(venv.reset)(jax.random.split(k_env, num_envs))
        buf = buffer_lib.init(capacity, obs_size, act_size)

        def random_iter(carry, k):
            states, buf = carry
            actions = jax.random.uniform(k, (num_envs, act_size), jnp.float32, -1.0, 1.0)
            return step_envs(states, actions, buf), None

        (states, buf), _ = jax.lax.scan(random_iter, (states, buf), jax.random.split(k_rand, random_iterations))

        def train_iter(carry, k):
            ts, states, buf = carry
            k_act, k_up = jax.random.split(k)
            actions = algo.act(ts, states.obs, k_act, False)
            states, buf = step_envs(states, actions, buf)

            def one_update(ts, ku):
                k_s, k_u = jax.random.split(ku)
                batch = buffer_lib.sample(buf, k_s, batch_size)
                return algo.update(ts, batch, k_u)

            ts, metrics = jax.lax.scan(one_update, ts, jax.random.split(k_up, n_updates))
            return (ts, states, buf), jax.tree.map(jnp.mean, metrics)

        (ts, _, _), metrics = jax.lax.scan(train_iter, (ts, states, buf), jax.random.split(k_loop, iterations))
        return ts, metrics

    return jax.jit(train)


def episode_returns(env: Env, policy: Callable[[jax.Array, jax.Array], jax.Array], key: jax.Array,
                    beta: float, episodes: int = 16) -> dict[str, jax.Array]:
    """Mean undiscounted reward (i − β·c), incentive and cost of `episodes` episodes of `policy(obs, key)`."""

    def run(k):
        k_reset, k_run = jax.random.split(k)
        state = env.reset(k_reset)

        def body(carry, kk):
            st, alive = carry
            nxt = env.step(st, policy(st.obs, kk))
            out = (nxt.reward * alive, nxt.cost * alive)
            alive = alive * (1.0 - jnp.maximum(nxt.done, nxt.truncated))
            return (nxt, alive), out

        _, (inc, cost) = jax.lax.scan(body, (state, jnp.ones((), jnp.float32)),
                                      jax.random.split(k_run, env.episode_length))
        return inc.sum(), cost.sum()

    inc, cost = jax.vmap(run)(jax.random.split(key, episodes))
    return {"reward": jnp.mean(inc - beta * cost), "incentive": jnp.mean(inc), "cost": jnp.mean(cost)}
