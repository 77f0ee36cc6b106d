"""The training loop: one jitted chunk that steps the envs, fills the buffers and updates, per member.

Members (seeds × hyperparameter combinations) are a leading array axis, vmapped inside the chunk.
A chunk is one program, `iterations`: a loop over a given count of iterations, the one train.py,
the tests and the studies run (`chunk` calls it and summarises the rows); each iteration acts in
`num_envs` envs per member,
stores the transitions and runs `num_envs × utd` gradient updates. Python runs only between
chunks (logging, evaluation, checkpoints). Conditions that are the same for every member (random
exploration phase, update start, validation routing, auto-reset) are decided once per iteration
on unbatched counters, so `lax.cond` really skips work instead of computing both branches.

A program may pack several tasks (`TaskBlock`s of consecutive members, in task order): each task
steps its own batched env (their states differ in shape, so `MemberState.env` is then a tuple with
one state per block), observations are zero-padded to the widest task's for the networks and the
buffers, and everything else (acting, storing, the updates, the guards) runs over all members at
once. Each member's networks are initialised at its task's true observation size and widened with
zero input rows (`networks.widen_inputs`), so it computes what it would alone. One env keeps the
state and the program of a single-task run exactly.
"""

from __future__ import annotations

import dataclasses
from types import ModuleType
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs_mjx.env import Env, State
from envs_mjx.vector import VectorEnv
from opac2_jax import buffer as buffer_lib
from opac2_jax import networks
from opac2_jax.algos import Algorithm
from opac2_jax.algos.common import reset_keeping_alpha
from opac2_jax.training import batch_axes, eval_lanes
from opac2_jax.training import members as member_axis


@struct.dataclass
class MemberState:
    """Everything one member (a seed × hyperparameter combination) carries between iterations."""

    train: Any
    buffer: Any
    val_buffer: Any
    env: State | tuple[State, ...]  # one state per task block when several tasks are packed
    reset_keys: jax.Array
    key: jax.Array
    ep_incentive: jax.Array
    ep_cost: jax.Array
    ep_goals: jax.Array
    ep_length: jax.Array
    # Divergence guard: 0 while healthy, else why the member was frozen (see DIVERGENCE_REASONS) and when.
    diverged: jax.Array
    diverged_step: jax.Array
    # eval_lanes.Slots of the evaluations in flight (a tuple, one per task block, when several tasks
    # are packed); None without evaluation lanes, so such a state has the leaves it always had.
    evals: Any = None


DIVERGENCE_REASONS = {1: "a loss or parameter became non-finite", 2: "the env state (observation) became non-finite",
                      3: "the physics engine's contact or constraint buffers overflowed (raise --physics "
                         "naconmax=... / njmax=..., per env)"}


@struct.dataclass
class LoopState:
    """All members plus the counters shared by every member."""

    members: MemberState
    step: jax.Array  # env steps per member so far
    iteration: jax.Array
    eval_clock: Any = None  # eval_lanes.Clock of the evaluation slots (None without lanes)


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
    eval_slots: int = 0  # evaluations in flight at once, stepped inside the iterations (0: no lanes)
    eval_episodes: int = 1  # per member and mode (stochastic and mean action), of the lanes
    q_error_horizon: int = 500


def _nan_like_output(fn: Callable, *args) -> Any:
    """NaNs shaped like fn(*args): the metrics of a skipped branch."""
    return jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), jax.eval_shape(fn, *args))


@dataclasses.dataclass(frozen=True)
class TaskBlock:
    """One task of a packed program: its env and how many consecutive members train on it."""

    env: Env
    num_members: int
    algo_config: Any = None  # this task's static learner Config; None: the Trainer's algo_config
    name: str = ""  # for error messages


class EnvView(NamedTuple):
    """What the loop reads of the envs' states, [members, num_envs, ...] over all blocks, the
    observations zero-padded to the program's width."""

    obs: jax.Array
    final_obs: jax.Array
    reward: jax.Array
    cost: jax.Array
    done: jax.Array
    truncated: jax.Array
    goal_met: jax.Array
    overflow: jax.Array | None  # the physics engine's buffer overflow flag; None where no env has one
    exception: jax.Array  # 1 on a step the physics refused (metrics["cost_exception"]; 0 where an env has none)


def _exception(env: State) -> jax.Array:
    """The envs' refused-step flag (envs_mjx's `cost_exception`); zeros for an env without one (the toy env)."""
    return env.metrics.get("cost_exception", jnp.zeros_like(env.reward))


class Trainer:
    """Builds the jitted programs of one run: init and the iterations (with their evaluation lanes
    when `spec.eval_slots` > 0; `lanes` then drives them between calls).

    `envs` is one env (every member trains on it) or a sequence of `TaskBlock`s (members
    `[offset_j, offset_j + num_members_j)` train on task j). Tasks must share the action size and
    the learner's Config up to what `algo.pack_configs` merges; ValueError otherwise."""

    def __init__(self, envs: Env | Sequence[TaskBlock], algo: Algorithm, algo_config: Any, spec: LoopSpec):
        blocks = list(envs) if isinstance(envs, (list, tuple)) else [TaskBlock(envs, 0)]
        if not blocks:
            raise ValueError("a Trainer needs at least one task")
        self.blocks = tuple(dataclasses.replace(b, algo_config=algo_config if b.algo_config is None
                                                else b.algo_config) for b in blocks)
        self.packed = len(self.blocks) > 1
        self.algo = algo
        self.spec = spec
        action_sizes = {b.env.action_size for b in self.blocks}
        if len(action_sizes) > 1:
            sizes = ", ".join(f"{b.name or f'task {j}'} {b.env.action_size}" for j, b in enumerate(self.blocks))
            raise ValueError(f"tasks packed into one program must share the action size; got {sizes}")
        self.algo_config = (algo.pack_configs([b.algo_config for b in self.blocks]) if self.packed
                            else self.blocks[0].algo_config)
        self.obs_width = max(b.env.observation_size for b in self.blocks)
        self.action_size = self.blocks[0].env.action_size
        self.venvs = tuple(VectorEnv(b.env, spec.num_envs) for b in self.blocks)
        self.member_slices = member_axis.block_slices([b.num_members for b in self.blocks])  # [start, stop) of each block
        self.env, self.venv = self.blocks[0].env, self.venvs[0]
        self.lanes = (eval_lanes.BlockLanes([eval_lanes.Lanes(b.env, algo, spec.eval_slots, spec.eval_episodes,
                                                              spec.q_error_horizon, spec.batch_size, self.obs_width)
                                             for b in self.blocks], self.member_slices)
                      if spec.eval_slots > 0 else None)
        self.init = jax.jit(self._init)
        self.iterations = self.program()

    # ------------------------------------------------------------------ init
    def fresh_train(self, block: int, key: jax.Array, hparams: Any) -> Any:
        """One member's fresh learner on task `block`: initialised at the task's own observation
        size and Config, then widened to the program's observation width and Config."""
        b = self.blocks[block]
        train = self.algo.init(key, b.env.observation_size, self.action_size, b.algo_config, hparams)
        if not self.packed:
            return train
        train = networks.widen_inputs(train, b.env.observation_size, self.obs_width)
        return self.algo.to_packed(train.replace(obs_size=self.obs_width), self.algo_config)

    def _init_member(self, block: int, key: jax.Array, hparams: Any) -> MemberState:
        k_algo, k_env, k_run = jax.random.split(key, 3)
        obs_size, act_size = self.obs_width, self.action_size
        train = self.fresh_train(block, k_algo, hparams)
        env_state, reset_keys = self.venvs[block].reset(k_env)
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
        total = self.member_slices[-1][1]
        if total and keys.shape[0] != total:
            raise ValueError(f"{keys.shape[0]} member keys for {total} members "
                             f"({' + '.join(str(b.num_members) for b in self.blocks)})")
        if not self.packed:
            members = jax.vmap(lambda k, hp: self._init_member(0, k, hp))(keys, hparams)
        else:
            parts = [jax.vmap(lambda k, hp, j=j: self._init_member(j, k, hp))(keys[s:e], member_axis.rows(hparams, s, e))
                     for j, (s, e) in enumerate(self.member_slices)]
            members = member_axis.concat([p.replace(env=None) for p in parts]).replace(env=tuple(p.env for p in parts))
        clock = None
        if self.lanes is not None:
            members = members.replace(evals=self.lanes.init(members.train, members.val_buffer))
            clock = self.lanes.init_clock()
        return LoopState(members=members, step=jnp.zeros((), jnp.int32), iteration=jnp.zeros((), jnp.int32),
                         eval_clock=clock)

    # ------------------------------------------------------------------ the envs of all blocks
    def view(self, env: State | tuple[State, ...]) -> EnvView:
        """The loop's view of the members' env states (see EnvView)."""
        if not self.packed:
            return EnvView(env.obs, env.info["final_obs"], env.reward, env.cost, env.done, env.truncated,
                           env.metrics["goal_met"], env.metrics.get("physics_overflow"), _exception(env))
        pad = lambda x: networks.pad_observations(x, self.obs_width)  # noqa: E731
        cat = lambda f: jnp.concatenate([f(st) for st in env])  # noqa: E731
        has_overflow = any("physics_overflow" in st.metrics for st in env)
        return EnvView(
            obs=cat(lambda st: pad(st.obs)), final_obs=cat(lambda st: pad(st.info["final_obs"])),
            reward=cat(lambda st: st.reward), cost=cat(lambda st: st.cost), done=cat(lambda st: st.done),
            truncated=cat(lambda st: st.truncated), goal_met=cat(lambda st: st.metrics["goal_met"]),
            overflow=cat(lambda st: st.metrics.get("physics_overflow", jnp.zeros_like(st.reward)))
            if has_overflow else None, exception=cat(_exception))

    def _step_envs(self, env: State | tuple[State, ...], actions: jax.Array, reset_keys: jax.Array,
                   evals: Any = None, clock: Any = None) -> tuple[State | tuple[State, ...], jax.Array, Any]:
        """Each block's batched env steps its members' envs in one call, with that block's
        evaluation lanes (when there are any) in the same call; returns the envs, the reset keys
        and the evaluation slots."""
        def step(j: int, states: State, acts: jax.Array, keys: jax.Array, slots: Any) -> tuple[State, jax.Array, Any]:
            lead = acts.shape[:2]  # [members, envs]
            flat = lambda x: batch_axes.fold(x, lead)  # noqa: E731
            unflat = lambda x: batch_axes.unfold(x, lead)  # noqa: E731
            venv = self.venvs[j]
            if self.lanes is None:
                states, keys = venv.step(flat(states), flat(acts), flat(keys))
            else:
                inner = venv.inner(flat(states))
                stepped, slots = self.lanes.blocks[j].step_along(inner, flat(acts), slots, clock)
                states, keys = venv.auto_reset(stepped, flat(keys))
            return unflat(states), unflat(keys), slots

        if not self.packed:
            return step(0, env, actions, reset_keys, evals)
        slots = evals if evals is not None else (None,) * len(self.blocks)
        out = [step(j, st, actions[s:e], reset_keys[s:e], sl)
               for j, (st, (s, e), sl) in enumerate(zip(env, self.member_slices, slots))]
        return (tuple(o[0] for o in out), jnp.concatenate([o[1] for o in out]),
                None if evals is None else tuple(o[2] for o in out))

    # ------------------------------------------------------------------ one iteration
    def _act(self, members: MemberState, keys: jax.Array, explore: jax.Array) -> jax.Array:
        shape = (self.spec.num_envs, self.action_size)

        def uniform(_):
            return jax.vmap(lambda k: jax.random.uniform(k, shape, jnp.float32, -1.0, 1.0))(keys)

        def policy(_):
            obs = self.view(members.env).obs
            return jax.vmap(lambda ts, obs, k: self.algo.act(ts, obs, k, False))(members.train, obs, keys)

        return jax.lax.cond(explore, uniform, policy, None)

    def _env_step(self, members: MemberState, actions: jax.Array, clock: Any = None) -> tuple[MemberState, dict]:
        states, reset_keys, evals = self._step_envs(members.env, actions, members.reset_keys, members.evals, clock)
        view = self.view(states)
        ended = jnp.logical_or(view.done > 0, view.truncated > 0)
        goal = view.goal_met.astype(jnp.float32)
        inc, cost = members.ep_incentive + view.reward, members.ep_cost + view.cost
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
            "exceptions": (endf * view.exception).sum(-1),  # a refused step ends its episode: one at most
        }
        keep = 1.0 - endf
        new = members.replace(env=states, reset_keys=reset_keys, evals=evals, ep_incentive=inc * keep, ep_cost=cost * keep,
                              ep_goals=goals * keep, ep_length=length * keep)
        return new, episode

    def _store(self, members: MemberState, obs: jax.Array, actions: jax.Array, to_val: jax.Array) -> MemberState:
        st = self.view(members.env)
        tr = buffer_lib.Transition(
            obs=obs, action=actions, incentive=st.reward, cost=st.cost, next_obs=st.final_obs,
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

        def reset(t):
            if not self.packed:
                return jax.vmap(self.algo.reset_networks)(t, keys)
            # Each block's fresh learners come from the program's own init (true fan-in, widened).
            return member_axis.concat([
                jax.vmap(lambda ts, k, j=j: reset_keeping_alpha(
                    lambda key, *_: self.fresh_train(j, key, ts.hparams), ts, k))(member_axis.rows(t, s, e), keys[s:e])
                for j, (s, e) in enumerate(self.member_slices)])

        train = jax.lax.cond(due, reset, lambda t: t, members.train)
        return members.replace(train=train)

    def _guard_env(self, members: MemberState, step: jax.Array) -> MemberState:
        view = self.view(members.env)
        bad_obs = jnp.logical_not(jnp.all(jnp.isfinite(view.obs), axis=(1, 2)))
        overflow = view.overflow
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
        obs = self.view(members.env).obs
        with jax.named_scope("env_step"):
            members, episode = self._env_step(members, actions, state.eval_clock)
        clock = None if self.lanes is None else self.lanes.advance(state.eval_clock)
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
        return (LoopState(members=members, step=step, iteration=state.iteration + 1, eval_clock=clock),
                {**metrics, **episode})

    def chunk(self, state: LoopState, count: int | None = None) -> tuple[LoopState, dict]:
        """Run `count` iterations (default `chunk_iterations`) of the one loop program train.py runs,
        `iterations`; return per-member metrics summed/averaged over them. `state` is donated."""
        count = self.spec.chunk_iterations if count is None else count
        state, rows = self.iterations(state, np.int32(count))
        return state, summarize(jax.tree.map(lambda r: r[:count], rows))

    def program(self, out_shardings: Any = None) -> Callable[..., tuple[LoopState, dict]]:
        """`iterations`, jitted with the state donated; `out_shardings` pins where the returned state
        lives (`training.sharding` keeps it on the members' mesh)."""
        placed = {} if out_shardings is None else {"out_shardings": out_shardings}
        return jax.jit(self._iterations, donate_argnums=0, **placed)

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


EPISODE_KEYS = ("episodes", "incentive", "cost", "reward", "goals", "length", "exceptions")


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
