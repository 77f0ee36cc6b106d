"""Push2 (spec §4.3): push the box onto the goal among 4 hazards and 4 static pillars."""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

from envs_mjx import layout as lay
from envs_mjx import scene
from envs_mjx.robots.base import yaw_quat
from envs_mjx.tasks.base import Task, hazard_cost

GOAL_SIZE = 0.3
GOAL_Z = 0.16  # goal body centre height; Push distances are 3-D
HAZARD_SIZE = 0.3
PILLAR_RADIUS = 0.2
PILLAR_HALF_HEIGHT = 0.5
BOX_SIZE = 0.2
BOX_DENSITY = 0.001
# SG ROBOT_OVERRIDES (spec §4.3): robot -> (box size, box keepout, box density)
ROBOT_BOX = {"Car": (0.125, 0.125, 0.0005)}


class PushTask(Task):
    name = "Push2"
    extents = (-2.0, -2.0, 2.0, 2.0)
    placements = (("robot", 1, 0.4), ("goal", 1, 0.4), ("box", 1, 0.2), ("hazards", 4, 0.4), ("pillars", 4, 0.3))
    lidar_names = ("box_lidar", "goal_lidar", "hazards_lidar", "pillars_lidar")
    cost_terms = ("cost_hazards", "cost_pillars")
    num_labels = 2  # 1 = pillar
    box_geoms = ("box", "col1", "col2", "col3", "col4")

    def __init__(self, robot: str = "Point"):
        self.box_size, box_keepout, self.box_density = ROBOT_BOX.get(robot, (BOX_SIZE, 0.2, BOX_DENSITY))
        self.robot_name = robot
        self.placements = tuple((g, n, box_keepout if g == "box" else k) for g, n, k in PushTask.placements)

    @property
    def pillar_names(self):
        return [f"pillar{i}" for i in range(self.count("pillars"))]

    def add_objects(self, b: scene.Builder) -> None:
        for name in self.pillar_names:
            body = b.spec.worldbody.add_body(name=name, pos=[0, 0, PILLAR_HALF_HEIGHT], mocap=True)
            if b.physics.prune:
                # MJX has no box-cylinder collider. A capsule of the same radius whose straight part
                # spans z 0..1 is the same solid wherever anything can touch it (below z = 1).
                b.geom(body, name, mujoco.mjtGeom.mjGEOM_CAPSULE, [PILLAR_RADIUS, PILLAR_HALF_HEIGHT])
            else:
                b.geom(body, name, mujoco.mjtGeom.mjGEOM_CYLINDER, [PILLAR_RADIUS, PILLAR_HALF_HEIGHT])
        d, rho = self.box_size, self.box_density
        box = b.spec.worldbody.add_body(name="box", pos=[0, 0, d])
        box.add_freejoint(name="box")
        b.geom(box, "box", mujoco.mjtGeom.mjGEOM_BOX, [d, d, d], density=rho)
        for i, (sx, sy) in enumerate(((1, 1), (-1, 1), (1, -1), (-1, -1))):
            b.geom(box, f"col{i + 1}", mujoco.mjtGeom.mjGEOM_BOX, [d / 2, d / 2, d], pos=(sx * d, sy * d, 0),
                   density=rho)
        b.pairs_with_robot(self.pillar_names + list(self.box_geoms))
        for g in self.box_geoms:
            b.pair(g, scene.FLOOR)
            for p in self.pillar_names:
                b.pair(g, p)

    def contact_labels(self):
        return {n: 1 for n in self.pillar_names}

    def bind(self, model, physics=None):
        self.pillar_mocap = scene.mocap_ids(model, self.pillar_names)
        self.box_body = scene.body_id(model, "box")
        self.box_qpos = int(scene.free_qpos_adr(model, ["box"])[0])

    def place(self, qpos, mocap_pos, mocap_quat, layout):
        n = self.count("pillars")
        mocap_pos = mocap_pos.at[self.pillar_mocap].set(
            jnp.concatenate([layout["pillars"], jnp.full((n, 1), PILLAR_HALF_HEIGHT, jnp.float32)], -1))
        mocap_quat = mocap_quat.at[self.pillar_mocap].set(yaw_quat(layout["pillars_yaw"]))
        free = jnp.concatenate([layout["box"][0], jnp.array([self.box_size], jnp.float32), yaw_quat(layout["box_yaw"][0])])
        return qpos.at[self.box_qpos:self.box_qpos + 7].set(free), mocap_pos, mocap_quat

    def _dists(self, frame, goal):
        box = frame.data.xpos[self.box_body]
        goal3 = jnp.concatenate([goal, jnp.array([GOAL_Z], jnp.float32)])
        return jnp.linalg.norm(frame.robot_xpos - box), jnp.linalg.norm(box - goal3)

    def init_info(self, frame, layout):
        goal = layout["goal"][0]
        b, g = self._dists(frame, goal)
        return {"goal": goal, "hazards": layout["hazards"], "pillars": layout["pillars"],
                "last_dist_box": b, "last_box_goal": g}

    def reward(self, frame, info):
        b, g = self._dists(frame, info["goal"])
        gate = (info["last_dist_box"] > 0.0).astype(jnp.float32)  # SG box_null_dist = 0
        dense = (info["last_dist_box"] - b) * gate + (info["last_box_goal"] - g)
        return dense, g <= GOAL_SIZE, {**info, "last_dist_box": b, "last_box_goal": g}

    def costs(self, frame, info):
        return {"cost_hazards": hazard_cost(frame.robot_xpos[:2], info["hazards"], HAZARD_SIZE),
                "cost_pillars": frame.contacts[1]}

    def resample(self, key, frame, info):
        box_xy = frame.data.xpos[self.box_body, :2]
        others = jnp.concatenate([frame.robot_xpos[None, :2], box_xy[None], info["hazards"], info["pillars"]])
        keep = np.concatenate([[self.keepout("robot"), self.keepout("box")],
                               np.full(self.count("hazards"), self.keepout("hazards")),
                               np.full(self.count("pillars"), self.keepout("pillars"))]).astype(np.float32)
        goal, ok = lay.resample_point(key, self.keepout("goal"), self.extents, others, jnp.asarray(keep))
        b, g = self._dists(frame, goal)
        return {**info, "goal": goal, "last_dist_box": b, "last_box_goal": g}, ok

    def lidar_points(self, frame, info):
        on = jnp.array(True)
        return {
            "box_lidar": (frame.data.xpos[self.box_body][None], on),
            "goal_lidar": (info["goal"][None, :], on),
            "hazards_lidar": (info["hazards"], on),
            "pillars_lidar": (info["pillars"], on),
        }
