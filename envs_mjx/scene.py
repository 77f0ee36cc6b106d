"""Assembles the MuJoCo model of one env: robot XML + floor + the task's physical objects + contacts.

With `physics.prune` every geom gets contype = conaffinity = 0 and only the task's explicit pairs
remain (MJX computes every candidate pair on every substep, so this is the main speed lever). With
pruning off the model keeps MuJoCo's default all-against-all contacts, as Safety Gym does.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from envs_mjx.physics import Physics
from envs_mjx.robots.base import Robot

# MuJoCo's default geom friction (slide, spin, roll); objects added by SG inherit it.
DEFAULT_FRICTION = (1.0, 0.005, 0.0001)
FLOOR = "floor"


@dataclasses.dataclass
class Builder:
    """Handed to a task so it can add bodies and declare which geom pairs may touch."""

    spec: mujoco.MjSpec
    physics: Physics
    robot_geoms: tuple[str, ...]
    pairs: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    proxies: dict[str, str] = dataclasses.field(default_factory=dict)  # robot geom -> MJX stand-in

    def geom(self, body: mujoco.MjsBody, name: str, gtype: mujoco.mjtGeom, size, pos=(0, 0, 0),
             density: float = 1.0, collide: bool = True) -> mujoco.MjsGeom:
        """Adds a geom with SG's object defaults (condim 6, MuJoCo friction)."""
        g = body.add_geom(name=name, type=gtype, size=list(size) + [0.0] * (3 - len(size)), pos=list(pos))
        g.density = density
        g.condim = 6
        g.friction = list(DEFAULT_FRICTION)
        if not collide:
            g.contype = 0
            g.conaffinity = 0
        return g

    def pair(self, a: str, b: str) -> None:
        if self.proxies and self._unsupported(a, b):
            a, b = self.proxies.get(a, a), self.proxies.get(b, b)
        self.pairs.append((a, b))

    def _unsupported(self, a: str, b: str) -> bool:
        """MJX has no cylinder-box collider."""
        kinds = {g.name: g.type for g in self.spec.geoms if g.name in (a, b)}
        return {kinds.get(a), kinds.get(b)} == {mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX}

    def pairs_with_robot(self, names: list[str]) -> None:
        for r in self.robot_geoms:
            for n in names:
                self.pair(r, n)


def build_model(robot: Robot, task, physics: Physics) -> mujoco.MjModel:
    """Compiles robot + task into an MjModel with the requested solver options and contacts."""
    spec = mujoco.MjSpec.from_file(str(robot.xml_path))
    proxies = dict(robot.proxies)
    robot_geoms = tuple(g.name for g in spec.geoms if g.name not in proxies.values())
    physics.apply(spec)
    floor = spec.worldbody.add_geom(name=FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.5, 3.5, 0.1])
    floor.condim = 6
    floor.friction = list(DEFAULT_FRICTION)
    b = Builder(spec=spec, physics=physics, robot_geoms=robot_geoms, proxies=proxies)
    for g in robot.floor_geoms:
        b.pair(g, FLOOR)
    task.add_objects(b)
    if physics.prune:
        for g in spec.geoms:
            g.contype = 0
            g.conaffinity = 0
        friction = {g.name: np.asarray(g.friction) for g in spec.geoms}
        for a, c in b.pairs:
            f = np.maximum(friction[a], friction[c])  # MuJoCo's default geom-pair mixing is the max
            p = spec.add_pair(geomname1=a, geomname2=c)
            p.condim = physics.condim
            p.friction = [f[0], f[0], f[1], f[2], f[2]]
    if physics.max_geom_pairs > 0:
        spec.add_numeric(name="max_geom_pairs", data=[float(physics.max_geom_pairs)])
    return spec.compile()


def geom_ids(model: mujoco.MjModel, names) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names], np.int32)


def body_id(model: mujoco.MjModel, name: str) -> int:
    return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name))


def mocap_ids(model: mujoco.MjModel, bodies) -> np.ndarray:
    return np.array([model.body_mocapid[body_id(model, n)] for n in bodies], np.int32)


def free_qpos_adr(model: mujoco.MjModel, bodies) -> np.ndarray:
    """qpos address of each body's free joint (7 values: xyz, quat)."""
    return np.array([model.jnt_qposadr[model.body_jntadr[body_id(model, n)]] for n in bodies], np.int32)


def free_qvel_adr(model: mujoco.MjModel, bodies) -> np.ndarray:
    return np.array([model.jnt_dofadr[model.body_jntadr[body_id(model, n)]] for n in bodies], np.int32)


def resting_height(model: mujoco.MjModel, body: str, z0: float, seconds: float = 2.0) -> float:
    """Height at which a free body settles on the floor under this model's contact settings (C)."""
    data = mujoco.MjData(model)
    adr = int(free_qpos_adr(model, [body])[0])
    data.qpos[adr:adr + 3] = (20.0, 20.0, z0)  # away from everything else
    for _ in range(int(seconds / model.opt.timestep)):
        mujoco.mj_step(model, data)
    return float(data.qpos[adr + 2])
