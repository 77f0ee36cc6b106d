"""Safety Gym's "pseudo" lidar (spec §7.2): object centres binned by ego angle, linear in distance,
with aliasing into the neighbouring bins. Pure array maths, so it jits and vmaps."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def ego_xy(robot_xpos: jax.Array, robot_xmat: jax.Array, points: jax.Array) -> jax.Array:
    """Object xy in the robot frame: R^T ((p_x, p_y, 0) - robot_xpos), keeping x and y (z dropped)."""
    pts = jnp.asarray(points, jnp.float32)
    world = jnp.concatenate([pts[:, :2], jnp.zeros_like(pts[:, :1])], axis=-1) - robot_xpos
    return (world @ robot_xmat)[:, :2]


def pseudo_lidar(
    robot_xpos: jax.Array,
    robot_xmat: jax.Array,
    points: jax.Array,
    num_bins: int = 16,
    max_dist: float = 3.0,
    alias: bool = True,
) -> jax.Array:
    """One lidar channel: obs[bin] = max over objects of max(0, max_dist - dist) / max_dist."""
    ego = ego_xy(jnp.asarray(robot_xpos, jnp.float32), jnp.asarray(robot_xmat, jnp.float32), points)
    dist = jnp.sqrt(jnp.sum(ego**2, axis=-1))
    angle = jnp.mod(jnp.arctan2(ego[:, 1], ego[:, 0]), 2 * jnp.pi)
    width = 2 * jnp.pi / num_bins
    k = jnp.floor(angle / width).astype(jnp.int32)
    k = jnp.clip(k, 0, num_bins - 1)  # angle may round up to exactly 2*pi in float32
    sensor = jnp.maximum(0.0, max_dist - dist) / max_dist
    obs = jnp.zeros((num_bins,), jnp.float32).at[k].max(sensor)
    if alias:
        a = jnp.clip((angle - k * width) / width, 0.0, 1.0)
        obs = obs.at[(k + 1) % num_bins].max(a * sensor)
        obs = obs.at[(k - 1) % num_bins].max((1 - a) * sensor)
    return obs
