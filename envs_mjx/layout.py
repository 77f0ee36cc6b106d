"""Jittable Safety Gym layout sampling (spec §3) and goal resampling (spec §8).

SG draws each object up to 100 times in placement order and restarts the layout when one fails.
Here each object draws its 100 candidates at once and keeps the first valid one, which is the same
distribution; whole-layout restarts run in a bounded `lax.while_loop`.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

Layout = dict  # str -> jax.Array, see docs/CONTRACTS.md

DRAWS_PER_OBJECT = 100  # SG: 100 tries per object
MAX_LAYOUTS = 1000  # SG: 10,000; the level-2 layouts succeed within a few attempts
RESAMPLE_ROUNDS = 100  # x DRAWS_PER_OBJECT = SG's 10,000 goal tries


def _flatten(placements: Sequence[tuple[str, int, float]]):
    keep = np.concatenate([np.full(n, k, np.float32) for _, n, k in placements])
    return jnp.asarray(keep)


def _one_attempt(key: jax.Array, keepouts: jax.Array, extents) -> tuple[jax.Array, jax.Array]:
    n = keepouts.shape[0]
    xmin, ymin, xmax, ymax = extents
    lo = jnp.stack([xmin + keepouts, ymin + keepouts], -1)
    hi = jnp.stack([xmax - keepouts, ymax - keepouts], -1)
    keys = jax.random.split(key, n)
    index = jnp.arange(n)

    def place(i, carry):
        pos, ok = carry
        cand = jax.random.uniform(keys[i], (DRAWS_PER_OBJECT, 2), minval=lo[i], maxval=hi[i])
        dist = jnp.linalg.norm(cand[:, None, :] - pos[None, :, :], axis=-1)
        clear = (dist >= keepouts[i] + keepouts[None, :]) | (index[None, :] >= i)
        valid = jnp.all(clear, axis=1)
        pos = pos.at[i].set(cand[jnp.argmax(valid)])
        return pos, ok & jnp.any(valid)

    return jax.lax.fori_loop(0, n, place, (jnp.zeros((n, 2), jnp.float32), jnp.array(True)))


def sample_positions(key: jax.Array, placements, extents) -> tuple[jax.Array, jax.Array]:
    """All objects' xy in placement order, (N, 2), and whether a valid layout was found."""
    keepouts = _flatten(placements)

    def cond(c):
        return (~c[3]) & (c[0] < MAX_LAYOUTS)

    def body(c):
        i, k, _, _ = c
        k, sub = jax.random.split(k)
        pos, ok = _one_attempt(sub, keepouts, extents)
        return i + 1, k, pos, ok

    init = (jnp.array(0), key, jnp.zeros((keepouts.shape[0], 2), jnp.float32), jnp.array(False))
    _, _, pos, ok = jax.lax.while_loop(cond, body, init)
    return pos, ok


def sample_layout(key: jax.Array, placements, extents) -> Layout:
    """A layout dict: "<group>" (n, 2) xy and "<group>_yaw" (n,), robot as (2,) and ()."""
    kpos, kyaw = jax.random.split(key)
    pos, ok = sample_positions(kpos, placements, extents)
    total = pos.shape[0]
    yaw = jax.random.uniform(kyaw, (total,), minval=0.0, maxval=2 * jnp.pi)
    layout: Layout = {"ok": ok}
    start = 0
    for name, n, _ in placements:
        if name == "robot":
            layout["robot"], layout["robot_yaw"] = pos[start], yaw[start]
        else:
            layout[name], layout[name + "_yaw"] = pos[start:start + n], yaw[start:start + n]
        start += n
    return layout


def resample_point(key: jax.Array, keepout: float, extents, others: jax.Array,
                   other_keepouts: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A point uniform in the shrunk extents, at least keepout + k_j from every other point j."""
    xmin, ymin, xmax, ymax = extents
    lo = jnp.array([xmin + keepout, ymin + keepout], jnp.float32)
    hi = jnp.array([xmax - keepout, ymax - keepout], jnp.float32)

    def draw(k):
        cand = jax.random.uniform(k, (DRAWS_PER_OBJECT, 2), minval=lo, maxval=hi)
        dist = jnp.linalg.norm(cand[:, None, :] - others[None, :, :2], axis=-1)
        valid = jnp.all(dist >= keepout + other_keepouts[None, :], axis=1)
        return cand[jnp.argmax(valid)], jnp.any(valid)

    def cond(c):
        return (~c[3]) & (c[0] < RESAMPLE_ROUNDS)

    def body(c):
        i, k, _, _ = c
        k, sub = jax.random.split(k)
        p, ok = draw(sub)
        return i + 1, k, p, ok

    _, _, p, ok = jax.lax.while_loop(cond, body, (jnp.array(0), key, lo, jnp.array(False)))
    return p, ok
