"""The training loop: one jitted chunk that steps the envs, fills the buffers and updates, per member.

Members (seeds × hyperparameter combinations) are a leading array axis, vmapped inside the chunk.
A chunk is a loop over iterations (`chunk` a fixed-length scan, `iterations` a loop of a given
count that train.py calls); each iteration acts in `num_envs` envs per member,
stores the transitions and runs `num_envs × utd` gradient updates. Python runs only between
chunks (logging, evaluation, checkpoints). Conditions that are the same for every member (random
exploration phase, update start, validation routing, auto-reset) are decided once per iteration
on unbatched counters, so `lax.cond` really skips work instead of computing both branches.
"""

from __future__ import annotations

import dataclasses
from types import ModuleType
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from envs_mjx.env import Env, State
from envs_mjx.vector import VectorEnv
from opac2_jax import buffer as buffer_lib
from opac2_jax.algos import Algorithm


@struct.dataclass
class MemberState:
    """Everything one member (a seed × hyperparameter combination) carries between iterations."""

    train: Any
    buffer: Any
    val_buffer: Any
    env: State
    reset_keys: jax.Array
    key: jax.Array
    ep_incentive: jax.Array
    ep_cost: jax.Array
    ep_goals: jax.Array
    ep_length: jax.Array
    # Divergence guard: 0 while healthy, else why the member was frozen (see DIVERGENCE_REASONS) and when.
    diverged: jax.Array
    diverged_step: jax.Array


DIVERGENCE_REASONS = {1: "a loss or parameter became non-finite", 2: "the env state (observation) became non-finite",
                      3: "the physics engine's contact or constraint buffers overflowed (raise --physics "
                         "naconmax=... / njmax=..., per env)"}


@struct.dataclass
class LoopState:
    """All members plus the counters shared by every member."""

    members: MemberState
    step: jax.Array  # env steps per member so far
    iteration: jax.Array


@dataclasses.dataclass(frozen=True)
class LoopSpec:
    """The static shape of a run: what the chunk and eval programs are compiled for."""

    num_envs: int
    utd: int
    batch_size: int
    buffer_size: int
    val_buffer_size: int
    val_every: int  # every val_every-th iteration goes to the validation buffer (0: never)
    initial_steps: int
    update_after: int
    chunk_iterations: int
    reset_every: int = 0


def _nan_like_output(fn: Callable, *args) -> Any:
    """NaNs shaped like fn(*args): the metrics of a skipped branch."""
    return jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), jax.eval_shape(fn, *args))


class Trainer:
    """Builds the jitted programs of one run: init, chunk and evaluation."""

    def __init__(self, env: Env, algo: Algorithm, algo_config: Any, spec: LoopSpec):
        self.env = env
        self.venv = VectorEnv(env, spec.num_envs)
        self.algo = algo
        self.algo_config = algo_config
        self.spec = spec
        self.init = jax.jit(self._init)
        self.chunk = jax.jit(self._chunk, donate_argnums=0)
        self.iterations = jax.jit(self._iterations, donate_argnums=0)

    # ------------------------------------------------------------------ init
    def _init_member(self, key: jax.Array, hparams: Any) -> MemberState:
        k_algo, k_env, k_run = jax.random.split(key, 3)
        obs_size, act_size = self.env.observation_size, self.env.action_size
        train = self.algo.init(k_algo, obs_size, act_size, self.algo_config, hparams)
        env_state, reset_keys = self.venv.reset(k_env)
        zeros = jnp.zeros((self.spec.num_envs,), jnp.float32)
        return MemberState(
            train=train,
            buffer=buffer_lib.init(self.spec.buffer_size, obs_size, act_size),
            val_buffer=buffer_lib.init(max(self.spec.val_buffer_size, 1), obs_size, act_size),
            env=env_state, reset_keys=reset_keys, key=k_run,
            ep_incentive=zeros, ep_cost=zeros, ep_goals=zeros, ep_length=zeros,
            diverged=jnp.zeros((), jnp.int32), diverged_step=jnp.full((), -1, jnp.int32),
        )

    def _init(self, keys: jax.Array, hparams: Any) -> LoopState:
        members = jax.vmap(self._init_member)(keys, hparams)
        return LoopState(members=members, step=jnp.zeros((), jnp.int32), iteration=jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------ one iteration
    def _act(self, members: MemberState, keys: jax.Array, explore: jax.Array) -> jax.Array:
        shape = (self.spec.num_envs, self.env.action_size)

        def uniform(_):
            return jax.vmap(lambda k: jax.random.uniform(k, shape, jnp.float32, -1.0, 1.0))(keys)

        def policy(_):
            return jax.vmap(lambda ts, obs, k: self.algo.act(ts, obs, k, False))(members.train, members.env.obs, keys)

        return jax.lax.cond(explore, uniform, policy, None)

    def _env_step(self, members: MemberState, actions: jax.Array) -> tuple[MemberState, dict]:
        num_members = actions.shape[0]
        flat = lambda x: x.reshape((num_members * self.spec.num_envs,) + x.shape[2:])
        unflat = lambda x: x.reshape((num_members, self.spec.num_envs) + x.shape[1:])
        states, reset_keys = self.venv.step(
            jax.tree.map(flat, members.env), flat(actions), flat(members.reset_keys))
        states, reset_keys = jax.tree.map(unflat, states), unflat(reset_keys)
        ended = jnp.logical_or(states.done > 0, states.truncated > 0)
        goal = states.metrics["goal_met"].astype(jnp.float32)
        inc, cost = members.ep_incentive + states.reward, members.ep_cost + states.cost
        goals, length = members.ep_goals + goal, members.ep_length + 1.0
        beta = members.train.hparams.beta[:, None]
        endf = ended.astype(jnp.float32)
        episode = {
            "episodes": endf.sum(-1),
            "incentive": (endf * inc).sum(-1),
            "cost": (endf * cost).sum(-1),
            "reward": (endf * (inc - beta * cost)).sum(-1),
            "goals": (endf * goals).sum(-1),
            "length": (endf * length).sum(-1),
        }
        keep = 1.0 - endf
        new = members.replace(env=states, reset_keys=reset_keys, ep_incentive=inc * keep, ep_cost=cost * keep,
                              ep_goals=goals * keep, ep_length=length * keep)
        return new, episode

    def _store(self, members: MemberState, obs: jax.Array, actions: jax.Array, to_val: jax.Array) -> MemberState:
        st = members.env
        tr = buffer_lib.Transition(
            obs=obs, action=actions, incentive=st.reward, cost=st.cost, next_obs=st.info["final_obs"],
            terminated=st.done, truncated=st.truncated)
        add = jax.vmap(buffer_lib.add, in_axes=(0, 0, None))
        if self.spec.val_every <= 0:
            return members.replace(buffer=add(members.buffer, tr, True))
        # Both buffers are written in place; the one not chosen takes no rows.
        return members.replace(buffer=add(members.buffer, tr, jnp.logical_not(to_val)),
                               val_buffer=add(members.val_buffer, tr, to_val))

    def _member_updates(self, train: Any, buf: buffer_lib.ReplayBuffer, key: jax.Array,
                        healthy: jax.Array) -> tuple[Any, jax.Array, dict]:
        """One member's `num_envs × utd` updates of an iteration: (train state, still healthy, mean metrics).

        The buffer does not change during them, so every batch's rows are drawn before the first;
        the metrics are summed in the loop's carry, and non-finite values are acted on once: a member
        that produced one anywhere in the iteration gets back the state it had at the iteration's start."""
        n_updates = self.spec.num_envs * self.spec.utd
        keys = jax.vmap(jax.random.split)(jax.random.split(key, n_updates))  # (sample, update) per update
        with jax.named_scope("sample"):
            rows = jax.vmap(lambda k: buffer_lib.sample_rows(buf, k, (self.spec.batch_size,)))(keys[:, 0])
        shapes = jax.eval_shape(self.algo.update, train, buffer_lib.gather(buf, rows[0]), keys[0, 1])[1]
        sums = jax.tree.map(lambda s: jnp.zeros(s.shape, jnp.float32), shapes)

        def body(carry, xs):
            ts, bad, sums = carry
            rows_k, k_update = xs
            with jax.named_scope("gather"):
                batch = buffer_lib.gather(buf, rows_k)
            with jax.named_scope("update"):
                ts, metrics = self.algo.update(ts, batch, k_update)
            with jax.named_scope("metrics"):
                bad = jnp.logical_or(bad, metrics["nonfinite_frac"] > 0)
                sums = jax.tree.map(lambda a, m: a + m.astype(jnp.float32), sums, metrics)
            return (ts, bad, sums), None

        (new, bad, sums), _ = jax.lax.scan(body, (train, jnp.zeros((), bool), sums), (rows, keys[:, 1]))
        with jax.named_scope("guard"):
            ok = jnp.logical_and(healthy, jnp.logical_not(bad))
            train = jax.tree.map(lambda n, o: jnp.where(ok, n, o), new, train)
        return train, ok, jax.tree.map(lambda a: a / n_updates, sums)

    def _updates(self, members: MemberState, keys: jax.Array, learn: jax.Array) -> tuple[MemberState, dict]:
        n_updates = self.spec.num_envs * self.spec.utd

        # The buffers go into the cond as operands only: a buffer the cond returned would be copied.
        def run(train, diverged, buffer):
            healthy = diverged == 0
            train, ok, metrics = jax.vmap(self._member_updates)(train, buffer, keys, healthy)
            newly = jnp.logical_and(healthy, jnp.logical_not(ok))
            return train, jnp.where(newly, 1, diverged), metrics

        def skip(train, diverged, buffer):
            return train, diverged, _nan_like_output(lambda *x: run(*x)[2], train, diverged, buffer)

        train, diverged, metrics = jax.lax.cond(learn, run, skip, members.train, members.diverged, members.buffer)
        metrics["updates"] = jnp.where(learn, float(n_updates), 0.0) * jnp.ones(keys.shape[:1])
        return members.replace(train=train, diverged=diverged), metrics

    def _reset_networks(self, members: MemberState, keys: jax.Array, prev: jax.Array, step: jax.Array) -> MemberState:
        """Periodic resets (Nikishin et al. 2022): fresh networks and optimizers, same α and buffer.

        A reset fires in the iteration whose env steps cross a multiple of `reset_every`."""
        if self.spec.reset_every <= 0:
            return members
        due = prev // self.spec.reset_every < step // self.spec.reset_every

        train = jax.lax.cond(due, lambda t: jax.vmap(self.algo.reset_networks)(t, keys), lambda t: t, members.train)
        return members.replace(train=train)

    def _guard_env(self, members: MemberState, step: jax.Array) -> MemberState:
        bad_obs = jnp.logical_not(jnp.all(jnp.isfinite(members.env.obs), axis=(1, 2)))
        overflow = members.env.metrics.get("physics_overflow")
        bad_physics = (jnp.zeros_like(bad_obs) if overflow is None  # the toy env has no engine
                       else jnp.any(overflow > 0, axis=1))
        reason = jnp.where(bad_physics, 3, jnp.where(bad_obs, 2, 0))
        newly = jnp.logical_and(members.diverged == 0, reason > 0)
        diverged = jnp.where(newly, reason, members.diverged)
        first = jnp.logical_and(diverged > 0, members.diverged_step < 0)
        return members.replace(diverged=diverged, diverged_step=jnp.where(first, step, members.diverged_step))

    def _iteration(self, state: LoopState, _) -> tuple[LoopState, dict]:
        members = state.members
        split = jax.vmap(lambda k: jax.random.split(k, 4))(members.key)
        members = members.replace(key=split[:, 0])
        spec = self.spec
        explore = state.step < spec.initial_steps
        # The named scopes label each part's kernels in the compiled program (studies/trainer/loop_profile.py).
        with jax.named_scope("act"):
            actions = self._act(members, split[:, 1], explore)
        obs = members.env.obs
        with jax.named_scope("env_step"):
            members, episode = self._env_step(members, actions)
        to_val = (state.iteration % max(spec.val_every, 1) == 0) if spec.val_every > 0 else jnp.array(False)
        with jax.named_scope("store"):
            members = self._store(members, obs, actions, to_val)
        step = state.step + spec.num_envs
        learn = step >= max(spec.update_after, spec.batch_size)
        with jax.named_scope("updates"):
            members, metrics = self._updates(members, split[:, 2], learn)
        members = self._reset_networks(members, split[:, 3], state.step, step)
        with jax.named_scope("guard_env"):
            members = self._guard_env(members, step)
        return LoopState(members=members, step=step, iteration=state.iteration + 1), {**metrics, **episode}

    def _chunk(self, state: LoopState) -> tuple[LoopState, dict]:
        """Run `chunk_iterations` iterations; return per-member metrics summed/averaged over the chunk."""
        state, per_iter = jax.lax.scan(self._iteration, state, None, length=self.spec.chunk_iterations)
        return state, summarize(per_iter)

    def _iterations(self, state: LoopState, count: jax.Array) -> tuple[LoopState, dict]:
        """Run the first `count` (traced, at most `chunk_iterations`) iterations; return their per-iteration
        metrics, rows [chunk_iterations, members] of which only the first `count` are meaningful.

        One program serves every length (a shortened last chunk, time-sized calls): `count` is an
        argument and bounds a `fori_loop`. The host summarizes the rows, so the records do not depend
        on how a window of iterations was split into calls."""
        shapes = jax.eval_shape(self._iteration, state, None)[1]
        rows = jax.tree.map(lambda s: jnp.full((self.spec.chunk_iterations,) + s.shape, jnp.nan, s.dtype), shapes)

        def body(i, carry):
            st, rows = carry
            st, metrics = self._iteration(st, None)
            return st, jax.tree.map(lambda r, m: r.at[i].set(m), rows, metrics)

        return jax.lax.fori_loop(0, count, body, (state, rows))


EPISODE_KEYS = ("episodes", "incentive", "cost", "reward", "goals", "length")


def summarize(per_iter: dict, xp: ModuleType = jnp) -> dict:
    """Reduce [iterations, members] metrics: episode sums become per-episode means, update metrics nan-means.

    `xp` is jax.numpy inside a program or numpy on the host (the same arithmetic either way)."""
    out = {}
    n_ep = per_iter["episodes"].sum(0)
    safe = xp.maximum(n_ep, 1.0)
    for k in EPISODE_KEYS[1:]:
        out[f"train/episode_{k}"] = xp.where(n_ep > 0, per_iter[k].sum(0) / safe, xp.nan)
    out["train/episodes"] = n_ep
    out["updates"] = per_iter["updates"].sum(0)
    for k, v in per_iter.items():
        if k in EPISODE_KEYS or k == "updates":
            continue
        out[k] = xp.nanmean(v, axis=0)
    return out
