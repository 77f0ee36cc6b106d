"""Shared env programs and hand-built layouts for the env tests.

Compiling one env step costs ~40-60 s on a 2-core CPU, so every test of an env shares ONE compiled
batched `reset_to` and ONE compiled batched `step` (batch BATCH, default physics), built on first use
and kept for the test process (`programs`). Single-env checks run as element 0 of a batch
(`tile` / `first`). Identical shapes everywhere also let the persistent compilation cache hit.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx

FAR = 30.0
BATCH = 8  # every env-level program runs this many envs side by side


class Programs(NamedTuple):
    env: object
    reset_to: object  # jit(vmap(env.reset_to)): (keys (B,), layouts (B, ...)) -> State (B, ...)
    step: object  # jit(vmap(env.step)): (State (B, ...), actions (B, A)) -> State (B, ...)
    sample_layout: object  # jit(vmap(env.sample_layout)): keys (B,) -> layouts (B, ...); no physics


_PROGRAMS: dict = {}
_ENVS: dict = {}


def programs(name: str, **options) -> Programs:
    """The test process's compiled programs for one env and resolved physics (options that resolve to the
    default, e.g. timestep=0.002, substeps=10 for the Point, share the default's programs). Raises
    NotImplementedError for envs that are not built yet (callers skip)."""
    made = (name, tuple(sorted(options.items())))
    if made not in _ENVS:
        _ENVS[made] = envs_mjx.make(name, **options)
    env = _ENVS[made]
    key = (name, env.physics)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = Programs(env, jax.jit(jax.vmap(env.reset_to)), jax.jit(jax.vmap(env.step)),
                                  jax.jit(jax.vmap(env.sample_layout)))
    return _PROGRAMS[key]


def keys(seed: int = 0) -> jax.Array:
    """BATCH raw uint32 keys (B, 2): the one key type every shared program is compiled for."""
    return jnp.stack([jax.random.PRNGKey(seed * BATCH + i) for i in range(BATCH)])


def reset_batch(p: Programs, seed: int = 0):
    """Same as vmap(env.reset)(keys(seed)), through the shared programs."""
    return reset_from_keys(p, keys(seed))


def reset_from_keys(p: Programs, env_keys: jax.Array):
    """Same as vmap(env.reset)(env_keys) for up to BATCH raw keys, through the shared programs (the batch
    is padded with copies of the last key, and the padding dropped from the result)."""
    n = env_keys.shape[0]
    padded = jnp.concatenate([env_keys, jnp.broadcast_to(env_keys[-1], (BATCH - n,) + env_keys.shape[1:])])
    k12 = jax.vmap(jax.random.split)(padded)  # env.reset: k1, k2 = split(key)
    layout = dict(p.sample_layout(k12[:, 0]))
    assert bool(layout.pop("ok").all())  # reset_to ignores "ok"; dropped so all callers share one program
    state = p.reset_to(k12[:, 1], layout)
    return state if n == BATCH else jax.tree.map(lambda v: v[:n], state)


def tile(tree, n: int = BATCH):
    """Stacks n copies of an unbatched pytree of arrays (layout, action, ...)."""
    return jax.tree.map(lambda v: jnp.broadcast_to(jnp.asarray(v), (n,) + jnp.shape(v)), tree)


def first(tree):
    """Element 0 of a batched pytree."""
    return jax.tree.map(lambda v: v[0], tree)


def reset_one(p: Programs, layout):
    """reset_to of one layout, as a batch of BATCH identical copies (returns the batch)."""
    layout = {k: (jnp.asarray(v, jnp.float32) if jnp.issubdtype(jnp.asarray(v).dtype, jnp.floating)
                  else jnp.asarray(v, jnp.int32)) for k, v in layout.items()}
    return p.reset_to(keys(0), tile(layout))


def step_one(p: Programs, state, action):
    """One step of a batch of identical copies with the same action for all."""
    return p.step(state, tile(jnp.asarray(action, jnp.float32)))


def parked_layout(env, robot=(0.0, 0.0), robot_yaw=0.0, **groups):
    out = {"robot": jnp.array(robot, jnp.float32), "robot_yaw": jnp.float32(robot_yaw)}
    for name, n, _ in env.task.placements:
        if name == "robot":
            continue
        xy = np.stack([FAR + 2.0 * np.arange(n), np.full(n, FAR)], -1)
        if name in groups:
            given = np.asarray(groups[name], np.float32).reshape(-1, 2)
            xy[: len(given)] = given
        out[name] = jnp.asarray(xy, jnp.float32)
        out[name + "_yaw"] = jnp.zeros((n,), jnp.float32)
    if "buttons" in out:
        out["goal_button"] = jnp.int32(groups.get("goal_button", 0))
    return out
