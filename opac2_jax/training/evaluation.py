"""Evaluation episodes and the paper's value diagnostics, all inside jit.

- Evaluation: `eval_episodes` episodes per member with the stochastic policy and as many with the
  mean action, run side by side in one batch of envs.
- Q-estimation error (paper Fig. 1): on the evaluation episodes, the critic's estimate Q(s_t, a_t)
  minus the discounted Monte Carlo return G_t that followed. G_t is computed from the whole
  episode, but only the first `q_error_horizon` steps are scored, so the truncated tail weighs at
  most γ^(1000 - horizon) (0.99^500 ≈ 0.7%) of a return: we drop it rather than bootstrap it, which
  would reuse the critic being judged. OPAC² and SAC are scored on their stochastic episodes (the
  policy their critic evaluates); TD3 on its deterministic ones. For twin critics, "q" is the
  value the algorithm bootstraps with (the min) and each twin is reported too.
- Validation TD error (Li et al. 2023): TD errors δ of the current critic on held-out transitions
  that were never sampled for training.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from envs_mjx.env import Env
from opac2_jax import buffer as buffer_lib
from opac2_jax.algos import Algorithm


def discounted_returns(rewards: jax.Array, terminated: jax.Array, gamma: jax.Array) -> jax.Array:
    """G_t = r_t + γ (1 - d_t) G_{t+1} along axis 0, with G_T = 0 past the last step."""
    def body(g_next, x):
        r, d = x
        g = r + gamma * (1.0 - d) * g_next
        return g, g

    _, g = jax.lax.scan(body, jnp.zeros_like(rewards[0]), (rewards, terminated), reverse=True)
    return g


def validation_td(algo: Algorithm, train: Any, val_buffer: Any, key: jax.Array, batch_size: int,
                  num_batches: int = 4) -> dict[str, jax.Array]:
    """Mean δ, mean δ² (the paper's "validation TD error variance") and the spread of δ² over held-out data."""
    def one(k):
        k_s, k_td = jax.random.split(k)
        batch = buffer_lib.sample(val_buffer, k_s, batch_size)
        return algo.td_error(train, batch, k_td)

    delta = jax.vmap(one)(jax.random.split(key, num_batches)).reshape(-1)
    ready = val_buffer.size >= batch_size
    nan = jnp.float32(jnp.nan)
    sq = delta ** 2
    return {
        "diag/td_val_mean": jnp.where(ready, delta.mean(), nan),
        "diag/td_val_var": jnp.where(ready, sq.mean(), nan),
        "diag/td_val_sq_var": jnp.where(ready, sq.var(), nan),
    }


class Evaluator:
    """Jitted evaluation of all members at once; returns a dict of [members] arrays."""

    def __init__(self, env: Env, algo: Algorithm, episodes: int, q_error_horizon: int, batch_size: int):
        self.env = env
        self.algo = algo
        self.episodes = episodes
        self.horizon = min(q_error_horizon, env.episode_length)
        self.batch_size = batch_size
        self.score_deterministic = algo.deterministic_eval
        self.evaluate = jax.jit(jax.vmap(self._member))

    def _member(self, train: Any, val_buffer: Any, key: jax.Array) -> dict[str, jax.Array]:
        n = self.episodes
        det = jnp.arange(2 * n) >= n
        k_reset, k_run, k_td = jax.random.split(key, 3)
        state = jax.vmap(self.env.reset)(jax.random.split(k_reset, 2 * n))

        def body(carry, k):
            st, alive = carry
            keys = jax.random.split(k, 2)
            a_sto = self.algo.act(train, st.obs, keys[0], False)
            a_det = self.algo.act(train, st.obs, keys[1], True)
            action = jnp.where(det[:, None], a_det, a_sto)
            q = self.algo.q_estimate(train, st.obs, action)
            nxt = jax.vmap(self.env.step)(st, action)
            rec = {"incentive": nxt.reward * alive, "cost": nxt.cost * alive,
                   "goals": nxt.metrics["goal_met"].astype(jnp.float32) * alive, "alive": alive,
                   "terminated": nxt.done, "q": q}
            alive = alive * (1.0 - jnp.maximum(nxt.done, nxt.truncated))
            return (nxt, alive), rec

        _, traj = jax.lax.scan(body, (state, jnp.ones((2 * n,), jnp.float32)), jax.random.split(k_run, self.env.episode_length))
        beta = train.hparams.beta
        gamma = train.hparams.gamma
        reward = traj["incentive"] - beta * traj["cost"]
        out = {}
        for prefix, mask in (("eval", ~det), ("eval_det", det)):
            w = mask.astype(jnp.float32) / n
            out[f"{prefix}/reward"] = (reward.sum(0) * w).sum()
            out[f"{prefix}/incentive"] = (traj["incentive"].sum(0) * w).sum()
            out[f"{prefix}/cost"] = (traj["cost"].sum(0) * w).sum()
            out[f"{prefix}/goals"] = (traj["goals"].sum(0) * w).sum()
            out[f"{prefix}/length"] = (traj["alive"].sum(0) * w).sum()

        g = discounted_returns(reward, traj["terminated"], gamma)
        scored = (det == self.score_deterministic).astype(jnp.float32)
        h = self.horizon
        weight = traj["alive"][:h] * scored[None, :]
        total = jnp.maximum(weight.sum(), 1.0)
        mc = g[:h]
        out["diag/mc_return"] = (mc * weight).sum() / total
        abs_mc = (jnp.abs(mc) * weight).sum() / total
        for name, q in traj["q"].items():
            err = ((q[:h] - mc) * weight).sum() / total
            tag = "q" if name == "q" else name
            out[f"diag/{tag}_error"] = err
            if name == "q":
                out["diag/q_abs_error"] = (jnp.abs(q[:h] - mc) * weight).sum() / total
                out["diag/q_error_norm"] = err / jnp.maximum(abs_mc, 1e-6)
                out["diag/q_mean"] = (q[:h] * weight).sum() / total
        out.update(validation_td(self.algo, train, val_buffer, k_td, self.batch_size))
        return out
