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

The members of a packed program (several tasks, `loop.TaskBlock`) are evaluated each on its own
task by `PackedEvaluator`: one `Evaluator` per task, observations zero-padded to the program's width.
`opac2_jax.training.eval_lanes` plays the same episodes inside the training iterations
(--eval-mode lanes) with the step and metric functions below, so both give the same records.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp

from envs_mjx.env import Env
from opac2_jax import buffer as buffer_lib
from opac2_jax.algos import Algorithm
from opac2_jax.networks import pad_observations
from opac2_jax.training import members as member_axis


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


def deterministic_lanes(episodes: int) -> jax.Array:
    """Which of the 2 x `episodes` lanes act with the mean action: the second half."""
    return jnp.arange(2 * episodes) >= episodes


def episode_start(env: Env, key: jax.Array, episodes: int) -> tuple[Any, jax.Array, jax.Array]:
    """An evaluation's fresh env states (2 x `episodes`), its per-step keys [episode_length] and its
    validation-TD key, all drawn from the member's evaluation key."""
    k_reset, k_run, k_td = jax.random.split(key, 3)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, 2 * episodes))
    return state, jax.random.split(k_run, env.episode_length), k_td


def lane_actions(algo: Algorithm, train: Any, obs: jax.Array, key: jax.Array, det: jax.Array,
                 obs_width: int) -> tuple[jax.Array, dict[str, jax.Array]]:
    """One step's actions of the evaluation lanes (stochastic or mean action per lane) and Q(s, a);
    observations are zero-padded to the networks' input width."""
    keys = jax.random.split(key, 2)
    obs = pad_observations(obs, obs_width)
    a_sto = algo.act(train, obs, keys[0], False)
    a_det = algo.act(train, obs, keys[1], True)
    action = jnp.where(det[:, None], a_det, a_sto)
    return action, algo.q_estimate(train, obs, action)


def lane_record(nxt: Any, alive: jax.Array, q: dict[str, jax.Array]) -> tuple[dict[str, Any], jax.Array]:
    """What the metrics keep of one step (masked by `alive`, 0 after a lane's episode ended) and the next mask."""
    rec = {"incentive": nxt.reward * alive, "cost": nxt.cost * alive,
           "goals": nxt.metrics["goal_met"].astype(jnp.float32) * alive, "alive": alive,
           "terminated": nxt.done, "q": q}
    return rec, alive * (1.0 - jnp.maximum(nxt.done, nxt.truncated))


def episode_metrics(traj: dict[str, Any], hparams: Any, episodes: int, horizon: int,
                    score_deterministic: bool) -> dict[str, jax.Array]:
    """The evaluation's metrics and Q diagnostics from its records, each [episode_length, 2 x episodes]."""
    det, n, h = deterministic_lanes(episodes), episodes, horizon
    reward = traj["incentive"] - hparams.beta * traj["cost"]
    out = {}
    for prefix, mask in (("eval", ~det), ("eval_det", det)):
        w = mask.astype(jnp.float32) / n
        out[f"{prefix}/reward"] = (reward.sum(0) * w).sum()
        out[f"{prefix}/incentive"] = (traj["incentive"].sum(0) * w).sum()
        out[f"{prefix}/cost"] = (traj["cost"].sum(0) * w).sum()
        out[f"{prefix}/goals"] = (traj["goals"].sum(0) * w).sum()
        out[f"{prefix}/length"] = (traj["alive"].sum(0) * w).sum()

    g = discounted_returns(reward, traj["terminated"], hparams.gamma)
    scored = (det == score_deterministic).astype(jnp.float32)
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
    return out


class Evaluator:
    """Jitted evaluation of all members at once, as one rollout; returns a dict of [members] arrays.

    `--eval-mode lanes` steps the same episodes inside the training iterations instead
    (`opac2_jax.training.eval_lanes`); both are built from the functions above."""

    def __init__(self, env: Env, algo: Algorithm, episodes: int, q_error_horizon: int, batch_size: int,
                 obs_width: int | None = None):
        self.env = env
        self.obs_width = env.observation_size if obs_width is None else obs_width  # the networks' input width
        self.algo = algo
        self.episodes = episodes
        self.horizon = min(q_error_horizon, env.episode_length)
        self.batch_size = batch_size
        self.score_deterministic = algo.deterministic_eval
        self.evaluate = jax.jit(jax.vmap(self._member))

    def _member(self, train: Any, val_buffer: Any, key: jax.Array) -> dict[str, jax.Array]:
        det = deterministic_lanes(self.episodes)
        state, step_keys, k_td = episode_start(self.env, key, self.episodes)

        def body(carry, k):
            st, alive = carry
            action, q = lane_actions(self.algo, train, st.obs, k, det, self.obs_width)
            nxt = jax.vmap(self.env.step)(st, action)
            rec, alive = lane_record(nxt, alive, q)
            return (nxt, alive), rec

        _, traj = jax.lax.scan(body, (state, jnp.ones((2 * self.episodes,), jnp.float32)), step_keys)
        out = episode_metrics(traj, train.hparams, self.episodes, self.horizon, self.score_deterministic)
        out.update(validation_td(self.algo, train, val_buffer, k_td, self.batch_size))
        return out


class PackedEvaluator:
    """Jitted evaluation of a packed program's members, each on its own task (an `Evaluator` per
    `TaskBlock`); returns a dict of [members] arrays in member order, as `Evaluator` does."""

    def __init__(self, blocks: Sequence[Any], algo: Algorithm, episodes: int, q_error_horizon: int,
                 batch_size: int):
        width = max(b.env.observation_size for b in blocks)
        slices = member_axis.block_slices([b.num_members for b in blocks])
        self.parts = [(start, stop, Evaluator(b.env, algo, episodes, q_error_horizon, batch_size, obs_width=width))
                      for (start, stop), b in zip(slices, blocks)]
        self.evaluate = jax.jit(self._evaluate)

    def _evaluate(self, train: Any, val_buffer: Any, keys: jax.Array) -> dict[str, jax.Array]:
        rows = member_axis.rows
        return member_axis.concat([jax.vmap(ev._member)(rows(train, s, e), rows(val_buffer, s, e), keys[s:e])
                                   for s, e, ev in self.parts])
