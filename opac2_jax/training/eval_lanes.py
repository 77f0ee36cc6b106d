"""Evaluation episodes stepped inside the training iterations, on frozen snapshots of the members.

An evaluation due at step t starts a *slot*: a copy of each member's train state at t, 2 x
eval_episodes fresh envs per member (its *lanes*: stochastic and mean-action episodes, drawn from
the keys `Evaluator` would use), the validation TD statistics of the copy on the held-out buffer
at t, and per-step records. Every training iteration steps the running slots' lanes by one step
in the same vmapped `env.step` call as the training envs (`Lanes.step_along`), so on a GPU, where
a call of a few hundred envs is latency-bound, the episodes cost almost nothing. Lanes are never
auto-reset: a lane whose episode ended steps on, masked by `alive`, as in `Evaluator`. After
episode_length iterations the slot is finished; `collect` turns its records into the metrics with
`evaluation.episode_metrics`, the arithmetic `Evaluator` uses, and frees it. `drain` steps the
lanes alone, to finish the slots still running at the end of a run.

Every slot's lanes are in every call (shapes are static), running or idle; an idle slot's lanes
keep their last state. `slot_count` sizes the slots so that a periodic evaluation always finds
one free; the host (`opac2_jax.run.evaluations`) drains the oldest slot when none is (the final
evaluation of a run whose end falls right after a periodic one, or a resume with another
--total-steps), so no evaluation is ever refused or delayed. The slots are part of the loop
state: a checkpoint holds them and a resume continues them where they were.

In a packed program (several `loop.TaskBlock`s) each block has its own `Lanes`, whose slots step in
that block's env call (`BlockLanes`); the blocks share one `Clock`. train.py uses the lanes with
--eval-mode lanes (the default on a GPU); with separate, `evaluation.Evaluator` plays the episodes.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from envs_mjx.env import Env, State
from opac2_jax.algos import Algorithm
from opac2_jax.networks import pad_observations
from opac2_jax.training.evaluation import (deterministic_lanes, episode_metrics, episode_start, lane_actions,
                                           lane_record, validation_td)
from opac2_jax.training import batch_axes
from opac2_jax.training import members as member_axis

MAX_SLOTS = 8  # past this, more evaluations in flight would cost more lanes in every call than draining


@struct.dataclass
class Slots:
    """One member's evaluation slots; every leaf has the slot axis first (then the member axis, in MemberState)."""

    train: Any  # the member's train state when the slot started
    env: State  # [slots, lanes]
    alive: jax.Array  # [slots, lanes]: 1 until the lane's episode ends
    step_keys: jax.Array  # [slots, episode_length, 2]: the keys of each step (Evaluator's)
    record: dict  # [slots, episode_length, lanes] per field of `evaluation.lane_record`
    td: dict  # [slots]: validation TD statistics of the snapshot at the slot's start


@struct.dataclass
class Clock:
    """Where each slot stands, the same for every member."""

    label: jax.Array  # [slots] int32: the env step of the snapshot; -1 for an idle slot
    count: jax.Array  # [slots] int32: steps the lanes have played


def slot_count(episode_length: int, num_envs: int, eval_every: int, chunk_iterations: int) -> int:
    """Slots enough that every periodic evaluation finds one free, plus one for the final evaluation.

    Evaluations start at chunk ends (every `chunk_iterations` iterations), at least `gap` iterations
    apart; a slot is busy for episode_length iterations and is freed by the end of the chunk it
    finishes in, so at most ceil(episode_length / gap) - 1 others are running when one starts."""
    if eval_every <= 0:
        return 0
    window = chunk_iterations * num_envs  # env steps per chunk
    gap = chunk_iterations * max(1, math.ceil((eval_every - window + 1) / window))
    return min(MAX_SLOTS, math.ceil(episode_length / gap) + 1)


def joint_step(env: Env, states: State, actions: jax.Array, lane_states: State,
               lanes_actions: jax.Array) -> tuple[State, State]:
    """One vmapped env.step over the training envs ([n]) and the evaluation lanes ([members, slots,
    lanes]), concatenated; returns both parts, the lanes in their own shape."""
    n, lead = actions.shape[0], lanes_actions.shape[:3]
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), states, batch_axes.fold(lane_states, lead))
    stepped = jax.vmap(env.step)(both, jnp.concatenate([actions, batch_axes.fold(lanes_actions, lead)]))
    return jax.tree.map(lambda x: x[:n], stepped), batch_axes.unfold(jax.tree.map(lambda x: x[n:], stepped), lead)


class Lanes:
    """The slots of one env's members: their state, their step inside an iteration, and the
    programs the host calls between iterations (start, collect, drain)."""

    def __init__(self, env: Env, algo: Algorithm, slots: int, episodes: int, q_error_horizon: int,
                 batch_size: int, obs_width: int | None = None):
        self.env = env
        self.obs_width = env.observation_size if obs_width is None else obs_width  # the networks' input width
        self.algo = algo
        self.slots = slots
        self.episodes = episodes
        self.lanes = 2 * episodes
        self.length = env.episode_length
        self.horizon = min(q_error_horizon, env.episode_length)
        self.batch_size = batch_size  # of the validation TD batches

    # ------------------------------------------------------------------ state
    def init_member(self, train: Any, val_buffer: Any) -> Slots:
        """Idle slots for one member (its fresh train state and buffer give the shapes)."""
        s, m, length = self.slots, self.lanes, self.length
        fresh = jax.vmap(self.env.reset)(jax.random.split(jax.random.PRNGKey(0), s * m))
        env = jax.tree.map(lambda x: x.reshape((s, m) + x.shape[1:]), fresh)
        no_action = jnp.zeros((m, self.env.action_size), jnp.float32)
        heads = jax.eval_shape(self.algo.q_estimate, train, pad_observations(fresh.obs[:m], self.obs_width), no_action)
        zeros = lambda: jnp.zeros((s, length, m), jnp.float32)  # noqa: E731
        record = {k: zeros() for k in ("incentive", "cost", "goals", "alive", "terminated")}
        record["q"] = {k: zeros() for k in heads}
        key = jax.random.PRNGKey(0)
        td = jax.eval_shape(lambda t, b: validation_td(self.algo, t, b, key, self.batch_size), train, val_buffer)
        return Slots(train=jax.tree.map(lambda x: jnp.broadcast_to(x, (s,) + x.shape), train), env=env,
                     alive=jnp.zeros((s, m), jnp.float32), step_keys=jnp.zeros((s, length) + key.shape, key.dtype),
                     record=record, td={k: jnp.full((s,), jnp.nan, jnp.float32) for k in td})

    def init_clock(self) -> Clock:
        return Clock(label=jnp.full((self.slots,), -1, jnp.int32), count=jnp.zeros((self.slots,), jnp.int32))

    def running(self, clock: Clock) -> jax.Array:
        return jnp.logical_and(clock.label >= 0, clock.count < self.length)

    # ------------------------------------------------------------------ one step of every slot
    def act(self, slots: Slots, clock: Clock) -> tuple[jax.Array, dict]:
        """The lanes' actions [members, slots, lanes, action] and Q(s, a), each slot by its snapshot."""
        det = deterministic_lanes(self.episodes)
        t = jnp.clip(clock.count, 0, self.length - 1)

        def slot(train, obs, keys, t):
            return lane_actions(self.algo, train, obs, keys[t], det, self.obs_width)

        return jax.vmap(lambda sl: jax.vmap(slot)(sl.train, sl.env.obs, sl.step_keys, t))(slots)

    def record(self, slots: Slots, clock: Clock, stepped: State, q: dict) -> Slots:
        """Keep the step of the running slots (records, alive masks, states); idle slots stay as they were."""
        running = self.running(clock)
        index = jnp.where(running, clock.count, self.length)  # past the end: the write is dropped
        rows = jnp.arange(self.slots)

        def keep(new, old):
            return jnp.where(running.reshape(running.shape + (1,) * (new.ndim - 1)), new, old)

        def member(sl, nxt, q):
            rec, alive = jax.vmap(lane_record)(nxt, sl.alive, q)
            record = jax.tree.map(lambda r, v: r.at[rows, index].set(v, mode="drop"), sl.record, rec)
            return sl.replace(env=jax.tree.map(keep, nxt, sl.env), alive=keep(alive, sl.alive), record=record)

        return jax.vmap(member)(slots, stepped, q)

    def advance(self, clock: Clock) -> Clock:
        """After the iteration's step: each running slot has played one more."""
        return clock.replace(count=clock.count + self.running(clock).astype(jnp.int32))

    def step_along(self, states: State, actions: jax.Array, slots: Slots, clock: Clock) -> tuple[State, Slots]:
        """Step the training envs (flat, without final_obs) and every slot's lanes in one env.step call;
        returns the stepped training envs and the slots with this step recorded."""
        with jax.named_scope("eval_lanes"):
            lanes_actions, q = self.act(slots, clock)
        stepped, lanes = joint_step(self.env, states, actions, slots.env, lanes_actions)
        with jax.named_scope("eval_lanes"):
            return stepped, self.record(slots, clock, lanes, q)

    # ------------------------------------------------------------------ host-called programs
    def start(self, slots: Slots, clock: Clock, train: Any, val_buffer: Any, keys: jax.Array, label: jax.Array,
              slot: jax.Array) -> tuple[Slots, Clock]:
        """Start slot `slot` on the members' train states at step `label`, with each member's
        evaluation key (as `Evaluator.evaluate` takes them)."""
        def member(sl, train, val_buffer, key):
            states, step_keys, k_td = episode_start(self.env, key, self.episodes)
            put = lambda a, v: a.at[slot].set(v)  # noqa: E731
            td = validation_td(self.algo, train, val_buffer, k_td, self.batch_size)
            return sl.replace(train=jax.tree.map(put, sl.train, train), env=jax.tree.map(put, sl.env, states),
                              alive=put(sl.alive, jnp.ones((self.lanes,), jnp.float32)),
                              step_keys=put(sl.step_keys, step_keys), td=jax.tree.map(put, sl.td, td))

        slots = jax.vmap(member)(slots, train, val_buffer, keys)
        return slots, Clock(label=clock.label.at[slot].set(label), count=clock.count.at[slot].set(0))

    def collect(self, slots: Slots, clock: Clock) -> tuple[Clock, jax.Array, dict]:
        """The metrics of every slot ([members, slots]; meaningful where `labels` >= 0: the finished
        ones, whose snapshot step it is) and the clock with those slots freed."""
        finished = jnp.logical_and(clock.label >= 0, clock.count >= self.length)

        def slot(record, train, td):
            out = episode_metrics(record, train.hparams, self.episodes, self.horizon, self.algo.deterministic_eval)
            return {**out, **td}

        metrics = jax.vmap(jax.vmap(slot))(slots.record, slots.train, slots.td)
        labels = jnp.where(finished, clock.label, -1)
        return clock.replace(label=jnp.where(finished, -1, clock.label)), labels, metrics

    def drain(self, slots: Slots, clock: Clock, steps: jax.Array) -> tuple[Slots, Clock]:
        """`steps` steps of the lanes alone (no training): the end of the run's last evaluations."""
        def body(_, carry):
            sl, ck = carry
            lanes_actions, q = self.act(sl, ck)
            lead = lanes_actions.shape[:3]
            nxt = jax.vmap(self.env.step)(batch_axes.fold(sl.env, lead), batch_axes.fold(lanes_actions, lead))
            nxt = batch_axes.unfold(nxt, lead)
            return self.record(sl, ck, nxt, q), self.advance(ck)

        return jax.lax.fori_loop(0, steps, body, (slots, clock))


class BlockLanes:
    """The lanes of every task block of a program (one for a single task): each block's slots step
    in that block's env call; the slots of a packed program are a tuple, one `Slots` per block
    (their env states differ in shape), and share one `Clock`."""

    def __init__(self, blocks: list[Lanes], member_slices: tuple[tuple[int, int], ...]):
        self.blocks = tuple(blocks)
        self.member_slices = member_slices
        self.packed = len(blocks) > 1
        self.length = max(b.length for b in blocks)
        if any(b.length != self.length for b in blocks):
            raise ValueError("evaluation lanes need the packed tasks to share the episode length")

    def _parts(self, tree: Any) -> list[Any]:
        if not self.packed:  # a single task's block is every member
            return [tree]
        return [member_axis.rows(tree, s, e) for s, e in self.member_slices]

    def _slots(self, evals: Any) -> tuple[Slots, ...]:
        return tuple(evals) if self.packed else (evals,)

    def _pack(self, slots: list[Slots]) -> Any:
        return tuple(slots) if self.packed else slots[0]

    def init(self, train: Any, val_buffer: Any) -> Any:
        """Idle slots for the members ([members, ...] train states and validation buffers)."""
        return self._pack([jax.vmap(lanes.init_member)(t, v) for lanes, t, v
                           in zip(self.blocks, self._parts(train), self._parts(val_buffer))])

    def init_clock(self) -> Clock:
        return self.blocks[0].init_clock()

    def advance(self, clock: Clock) -> Clock:
        return self.blocks[0].advance(clock)

    def start(self, evals: Any, clock: Clock, train: Any, val_buffer: Any, keys: jax.Array, label: jax.Array,
              slot: jax.Array) -> tuple[Any, Clock]:
        """`Lanes.start` of every block on its members."""
        out = [lanes.start(sl, clock, t, v, k, label, slot) for lanes, sl, t, v, k in zip(
            self.blocks, self._slots(evals), self._parts(train), self._parts(val_buffer), self._parts(keys))]
        return self._pack([o[0] for o in out]), out[0][1]

    def collect(self, evals: Any, clock: Clock) -> tuple[Clock, jax.Array, dict]:
        """`Lanes.collect` of every block, the metrics in member order."""
        out = [lanes.collect(sl, clock) for lanes, sl in zip(self.blocks, self._slots(evals))]
        return out[0][0], out[0][1], member_axis.concat([o[2] for o in out])

    def drain(self, evals: Any, clock: Clock, steps: jax.Array) -> tuple[Any, Clock]:
        """`Lanes.drain` of every block (each block's lanes in their own env calls)."""
        out = [lanes.drain(sl, clock, steps) for lanes, sl in zip(self.blocks, self._slots(evals))]
        return self._pack([o[0] for o in out]), out[0][1]


class Programs:
    """`BlockLanes.start`, `collect` and `drain` jitted for a run's state, each returning the slots and
    clock placed as the state holds them (on a mesh: members split, the clock replicated)."""

    def __init__(self, lanes: BlockLanes, state: Any, mesh: Any):
        self.lanes = lanes
        if mesh is None:
            slots_out = clock_out = None
        else:
            from opac2_jax.training.sharding import state_shardings

            placed = state_shardings(state, mesh)
            slots_out, clock_out = placed.members.evals, placed.eval_clock
        jit = lambda f, out, donate: jax.jit(f, donate_argnums=donate, out_shardings=out)  # noqa: E731
        self.start: Callable = jit(lanes.start, (slots_out, clock_out), (0, 1))
        self.collect: Callable = jit(lanes.collect, (clock_out, None, None), (1,))
        self.drain: Callable = jit(lanes.drain, (slots_out, clock_out), (0, 1))

    def lowered(self, state: Any, keys: Any) -> dict[str, Any]:
        """The three programs lowered for `state` (to compile side by side with the chunk)."""
        import numpy as np

        m, clock, i = state.members, state.eval_clock, np.int32(0)
        return {"start": self.start.lower(m.evals, clock, m.train, m.val_buffer, keys, i, i),
                "collect": self.collect.lower(m.evals, clock), "drain": self.drain.lower(m.evals, clock, i)}

    def use(self, compiled: dict[str, Any]) -> None:
        """Run the programs compiled from `lowered` from now on."""
        self.start, self.collect, self.drain = compiled["start"], compiled["collect"], compiled["drain"]


def strip(state: Any) -> Any:
    """`state` without its evaluation slots: the form of a checkpoint written before they existed."""
    return state.replace(members=state.members.replace(evals=None), eval_clock=None)


def refill(state: Any, template: Any) -> Any:
    """A stripped state completed with the (idle) slots of `template`."""
    return state.replace(members=state.members.replace(evals=template.members.evals),
                         eval_clock=template.eval_clock)
