"""A flat, fixed-capacity replay buffer held in device arrays.

The buffer is a pytree, so it lives inside the jitted training chunk, vmaps over members and
checkpoints like any other state. Writes scatter at modular indices (O(rows written), never a roll
of the whole buffer); sampling is uniform over the filled part, with replacement.

Truncation is not termination: `next_obs` is the real last observation of an episode cut by the
time limit (the auto-reset wrapper's `final_obs`), and learners bootstrap through it; only
`terminated` stops the bootstrap.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One or many (leading axis) environment steps; every field is float32."""

    obs: jax.Array
    action: jax.Array
    incentive: jax.Array
    cost: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@struct.dataclass
class ReplayBuffer:
    """Storage rows, the next row to write (wrapping) and how many rows hold data."""

    data: Transition
    index: jax.Array  # int32 scalar
    size: jax.Array  # int32 scalar

    @property
    def capacity(self) -> int:
        """Number of rows; static, read from the array shape."""
        return self.data.obs.shape[0]


def init(capacity: int, obs_size: int, action_size: int) -> ReplayBuffer:
    """An empty buffer of `capacity` rows; memory is allocated once, here."""
    if capacity <= 0:
        raise ValueError(f"capacity must be positive, got {capacity}")
    f32 = jnp.float32
    data = Transition(
        obs=jnp.zeros((capacity, obs_size), f32),
        action=jnp.zeros((capacity, action_size), f32),
        incentive=jnp.zeros((capacity,), f32),
        cost=jnp.zeros((capacity,), f32),
        next_obs=jnp.zeros((capacity, obs_size), f32),
        terminated=jnp.zeros((capacity,), f32),
        truncated=jnp.zeros((capacity,), f32),
    )
    return ReplayBuffer(data=data, index=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def add(buffer: ReplayBuffer, transitions: Transition, keep: jax.Array | bool = True) -> ReplayBuffer:
    """Insert n rows (leading axis of `transitions`) at the write index, overwriting the oldest on wrap.

    `keep` (a traced bool) False writes nothing and leaves the buffer as it was: choosing the buffer
    that takes a batch this way updates both in place, where a `lax.cond` between two writes copies
    every buffer it returns (the whole replay memory, each iteration)."""
    n = transitions.obs.shape[0]
    cap = buffer.capacity
    if n > cap:
        # Duplicate scatter indices would make the surviving row unspecified.
        raise ValueError(f"cannot add {n} rows to a buffer of capacity {cap}")
    keep = jnp.asarray(keep)
    rows = (buffer.index + jnp.arange(n, dtype=jnp.int32)) % cap
    rows = jnp.where(keep, rows, cap)  # out of bounds: dropped by the scatter
    data = jax.tree.map(
        lambda store, new: store.at[rows].set(new.astype(store.dtype).reshape((n,) + store.shape[1:]), mode="drop"),
        buffer.data,
        transitions,
    )
    added = jnp.where(keep, n, 0)
    return ReplayBuffer(
        data=data,
        index=((buffer.index + added) % cap).astype(jnp.int32),
        size=jnp.minimum(buffer.size + added, cap).astype(jnp.int32),
    )


def sample_rows(buffer: ReplayBuffer, key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Row indices of `shape`, uniform with replacement over the filled part (row 0 on an empty buffer)."""
    return jax.random.randint(key, shape, 0, jnp.maximum(buffer.size, 1))


def gather(buffer: ReplayBuffer, rows: jax.Array) -> Transition:
    """The stored transitions at `rows` (any shape of int indices)."""
    return jax.tree.map(lambda store: store[rows], buffer.data)


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """`batch_size` rows drawn uniformly, with replacement, from the filled part.

    On an empty buffer it returns copies of row 0 (zeros); callers gate updates on `size`.
    """
    return gather(buffer, sample_rows(buffer, key, (batch_size,)))
