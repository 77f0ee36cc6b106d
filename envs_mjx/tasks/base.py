"""The interface every task implements; the env class (`navigation.py`) is written against it."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

LIDAR_BINS = 16
LIDAR_MAX_DIST = 3.0
HAZARD_COST = 1.0  # SG constrain coefficients are all 1.0


class Frame(NamedTuple):
    """What a task may read after the final forward of a step."""

    data: Any  # mjx.Data
    robot_xpos: jax.Array  # (3,)
    robot_xmat: jax.Array  # (3, 3)
    contacts: jax.Array  # (num_labels,) active robot contacts per contact label


def hazard_cost(robot_xy: jax.Array, hazards: jax.Array, size: float) -> jax.Array:
    """SG: sum over hazards of (size - dist) where the robot origin is within `size` (xy)."""
    dist = jnp.linalg.norm(hazards - robot_xy[None, :2], axis=-1)
    return HAZARD_COST * jnp.sum(jnp.where(dist <= size, size - dist, 0.0))


class Task:
    """Static task description plus pure functions of (data, info). Subclasses fill these in."""

    name: str = ""
    extents: tuple[float, float, float, float] = (-2.0, -2.0, 2.0, 2.0)
    placements: tuple[tuple[str, int, float], ...] = ()
    lidar_names: tuple[str, ...] = ()  # obs keys, e.g. "goal_lidar"
    cost_terms: tuple[str, ...] = ()  # metric keys, e.g. "cost_hazards"
    num_labels: int = 1  # contact label 0 = not costed

    def count(self, group: str) -> int:
        return next(n for g, n, _ in self.placements if g == group)

    def keepout(self, group: str) -> float:
        return next(k for g, _, k in self.placements if g == group)

    # --- model -------------------------------------------------------------------------------
    def add_objects(self, b) -> None:
        """Add bodies and geoms to the builder and declare the contact pairs that matter."""

    def contact_labels(self) -> dict[str, int]:
        """geom name -> label counted when it touches a robot geom."""
        return {}

    def bind(self, model: mujoco.MjModel, physics=None) -> None:
        """Look up ids in the compiled model (numpy, static)."""

    # --- episode -----------------------------------------------------------------------------
    def place(self, qpos: jax.Array, mocap_pos: jax.Array, mocap_quat: jax.Array, layout: dict):
        return qpos, mocap_pos, mocap_quat

    def init_info(self, frame: Frame, layout: dict) -> dict:
        raise NotImplementedError

    def before_substep(self, data, info: dict):
        """Kinematic targets set before every mj_step (gremlins)."""
        return data

    def reward(self, frame: Frame, info: dict) -> tuple[jax.Array, jax.Array, dict]:
        """(dense reward before clipping, goal_met, info with updated distance trackers)."""
        raise NotImplementedError

    def costs(self, frame: Frame, info: dict) -> dict[str, jax.Array]:
        raise NotImplementedError

    def tick(self, info: dict) -> dict:
        """Per-step timers, after the cost and before the goal check."""
        return info

    def resample(self, key: jax.Array, frame: Frame, info: dict) -> tuple[dict, jax.Array]:
        """New goal after success; returns (info, ok). Distance trackers reset to the new goal."""
        raise NotImplementedError

    def lidar_points(self, frame: Frame, info: dict) -> dict[str, tuple[jax.Array, jax.Array]]:
        """obs key -> (points (n, 2|3), enabled scalar)."""
        raise NotImplementedError


def body_xy(data, ids: np.ndarray) -> jax.Array:
    return data.xpos[ids, :2]
