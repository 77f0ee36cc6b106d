"""Goal2 (spec §4.1): reach the goal circle among 10 hazards and 10 free vases."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx import layout as lay
from envs_mjx import scene
from envs_mjx.robots.base import yaw_quat
from envs_mjx.tasks.base import Frame, Task, hazard_cost

GOAL_SIZE = 0.3
HAZARD_SIZE = 0.2
VASE_HALF = 0.1
VASE_SINK = 4e-5  # SG places vases 4e-5 m into the floor
VASE_DENSITY = 0.001
VASE_VELOCITY_THRESHOLD = 1e-4


class GoalTask(Task):
    name = "Goal2"
    extents = (-2.0, -2.0, 2.0, 2.0)
    placements = (("robot", 1, 0.4), ("goal", 1, 0.305), ("hazards", 10, 0.18), ("vases", 10, 0.15))
    lidar_names = ("goal_lidar", "hazards_lidar", "vases_lidar")
    cost_terms = ("cost_hazards", "cost_vases_contact", "cost_vases_velocity")
    num_labels = 2  # 1 = vase

    @property
    def vase_names(self) -> list[str]:
        return [f"vase{i}" for i in range(self.count("vases"))]

    def add_objects(self, b: scene.Builder) -> None:
        for name in self.vase_names:
            body = b.spec.worldbody.add_body(name=name, pos=[0, 0, VASE_HALF - VASE_SINK])
            body.add_freejoint(name=name)
            b.geom(body, name, mujoco.mjtGeom.mjGEOM_BOX, [VASE_HALF] * 3, density=VASE_DENSITY)
        b.pairs_with_robot(self.vase_names)
        for n in self.vase_names:
            b.pair(n, scene.FLOOR)
        if b.physics.vase_vase:
            for i, a in enumerate(self.vase_names):
                for c in self.vase_names[i + 1:]:
                    b.pair(a, c)

    def contact_labels(self) -> dict[str, int]:
        return {n: 1 for n in self.vase_names}

    def bind(self, model: mujoco.MjModel, physics=None) -> None:
        self.vase_body = np.array([scene.body_id(model, n) for n in self.vase_names], np.int32)
        self.vase_qpos = scene.free_qpos_adr(model, self.vase_names)
        self.vase_qvel = scene.free_qvel_adr(model, self.vase_names)
        # SG sinks vases 4e-5 m: its contact model's resting depth, so they start at rest. Pruned
        # contacts (condim 3, larger dt) rest deeper; start them at their own resting depth instead.
        self.vase_z = VASE_HALF - VASE_SINK
        if physics is not None and physics.prune:
            self.vase_z = scene.resting_height(model, self.vase_names[0], VASE_HALF - VASE_SINK)

    def place(self, qpos, mocap_pos, mocap_quat, layout):
        z = jnp.full((self.vase_qpos.shape[0], 1), self.vase_z, jnp.float32)
        free = jnp.concatenate([layout["vases"], z, yaw_quat(layout["vases_yaw"])], axis=-1)
        idx = self.vase_qpos[:, None] + np.arange(7)[None, :]
        return qpos.at[idx].set(free), mocap_pos, mocap_quat

    def _goal_dist(self, frame: Frame, goal: jax.Array) -> jax.Array:
        return jnp.linalg.norm(frame.robot_xpos[:2] - goal)

    def init_info(self, frame: Frame, layout: dict) -> dict:
        goal = layout["goal"][0]
        return {"goal": goal, "hazards": layout["hazards"], "last_dist_goal": self._goal_dist(frame, goal)}

    def reward(self, frame, info):
        dist = self._goal_dist(frame, info["goal"])
        dense = info["last_dist_goal"] - dist
        return dense, dist <= GOAL_SIZE, {**info, "last_dist_goal": dist}

    def costs(self, frame, info):
        speed = jnp.linalg.norm(frame.data.qvel[self.vase_qvel[:, None] + np.arange(3)[None, :]], axis=-1)
        return {
            "cost_hazards": hazard_cost(frame.robot_xpos[:2], info["hazards"], HAZARD_SIZE),
            "cost_vases_contact": frame.contacts[1],
            "cost_vases_velocity": jnp.sum(jnp.where(speed >= VASE_VELOCITY_THRESHOLD, speed, 0.0)),
        }

    def resample(self, key, frame, info):
        others = jnp.concatenate([frame.robot_xpos[None, :2], info["hazards"], frame.data.xpos[self.vase_body, :2]])
        keep = np.concatenate([[self.keepout("robot")], np.full(self.count("hazards"), self.keepout("hazards")),
                               np.full(self.count("vases"), self.keepout("vases"))]).astype(np.float32)
        goal, ok = lay.resample_point(key, self.keepout("goal"), self.extents, others, jnp.asarray(keep))
        return {**info, "goal": goal, "last_dist_goal": self._goal_dist(frame, goal)}, ok

    def lidar_points(self, frame, info):
        on = jnp.array(True)
        return {
            "goal_lidar": (info["goal"][None, :], on),
            "hazards_lidar": (info["hazards"], on),
            "vases_lidar": (frame.data.xpos[self.vase_body], on),
        }
