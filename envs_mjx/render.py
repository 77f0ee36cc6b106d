"""Offscreen RGB frames of env states, through MuJoCo's Renderer.

Hazards and the goal are not physical bodies in envs_mjx (they live in the task state), so they are
drawn as extra scene geoms from `info`. MuJoCo picks its GL backend from `MUJOCO_GL` when it is
first imported: a machine without a display needs `MUJOCO_GL=egl` (or `osmesa`) set before that.
"""

from __future__ import annotations

import sys
from typing import Any, Mapping

import mujoco
import numpy as np

HAZARD_RGBA = (0.2, 0.2, 1.0, 0.6)
GOAL_RGBA = (0.1, 0.9, 0.1, 0.35)


def _add_disc(scene: mujoco.MjvScene, pos: np.ndarray, radius: float, half_height: float, rgba) -> None:
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CYLINDER, np.array([radius, half_height, 0.0]),
                        np.array([pos[0], pos[1], half_height]), np.eye(3).ravel(), np.asarray(rgba, np.float32))
    scene.ngeom += 1


class FrameRenderer:
    """Draws one env's state from above the arena; holds one GL context until `close`."""

    def __init__(self, env: Any, height: int = 240, width: int = 320):
        self.model = env.mj_model
        self._data = mujoco.MjData(self.model)
        self._renderer = mujoco.Renderer(self.model, height, width)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.lookat[:] = (0.0, 0.0, 0.0)
        self._camera.distance, self._camera.elevation, self._camera.azimuth = 7.0, -60.0, 90.0
        self._hazard_size = getattr(sys.modules[type(env.task).__module__], "HAZARD_SIZE", 0.2)

    def frame(self, qpos: np.ndarray, mocap_pos: np.ndarray, info: Mapping[str, np.ndarray]) -> np.ndarray:
        """(height, width, 3) uint8 of one state: positions from qpos / mocap_pos, hazards and goal from info."""
        self._data.qpos[:] = qpos
        if self.model.nmocap:
            self._data.mocap_pos[:] = mocap_pos
        mujoco.mj_forward(self.model, self._data)
        self._renderer.update_scene(self._data, self._camera)
        for h in np.asarray(info.get("hazards", np.zeros((0, 2)))):
            _add_disc(self._renderer.scene, h, self._hazard_size, 0.01, HAZARD_RGBA)
        if "goal" in info:
            _add_disc(self._renderer.scene, np.asarray(info["goal"]), 0.3, 0.15, GOAL_RGBA)
        return self._renderer.render()

    def close(self) -> None:
        self._renderer.close()
