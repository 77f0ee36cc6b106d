"""The task-agnostic Safety Gym navigation env: one robot + one task on MJX, following SG's step."""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs_mjx import engine as engines
from envs_mjx import layout as lay
from envs_mjx import scene
from envs_mjx.env import Env, State, select
from envs_mjx.lidar import pseudo_lidar
from envs_mjx.physics import Physics
from envs_mjx.robots.base import Robot
from envs_mjx.tasks.base import LIDAR_BINS, LIDAR_MAX_DIST, Frame, Task

REWARD_CLIP = 10.0
REWARD_GOAL = 1.0
REWARD_EXCEPTION = -10.0  # SG's reward_exception: the reward of a step MuJoCo refused
MJMAXVAL = 1e10  # MuJoCo's mjMAXVAL: larger |ctrl|, |qpos|, |qvel| or |qacc| is a warning (an exception in SG)


def refused(*arrays: jax.Array) -> jax.Array:
    """Whether MuJoCo would flag any of the values (mju_isBad: NaN, or magnitude above mjMAXVAL).

    Under mujoco_py every MuJoCo warning is a MujocoException, which SG turns into the end of the
    episode; `inf` compares above the bound, NaN with nothing, hence the negated comparison."""
    return jnp.any(jnp.stack([~jnp.all(jnp.abs(x) <= MJMAXVAL) for x in arrays]))


def contacts_of(data) -> "mjx.Contact":
    """The contact slots (moved under `_impl` in mjx >= 3.3.3)."""
    impl = getattr(data, "_impl", None)
    return impl.contact if impl is not None and hasattr(impl, "contact") else data.contact


_OBS_DIM = {"hinge_pos": 2, "ballquat": 9}  # SG's observed sizes where they differ from the raw sensor


def _sensor_kind(m: mujoco.MjModel, sid: int) -> str:
    """SG transforms joint sensors by kind (spec §7.1): hinge jointpos and ballquat; the rest is raw."""
    t = m.sensor_type[sid]
    if t == mujoco.mjtSensor.mjSENS_JOINTPOS and m.jnt_type[m.sensor_objid[sid]] == mujoco.mjtJoint.mjJNT_HINGE:
        return "hinge_pos"
    if t == mujoco.mjtSensor.mjSENS_BALLQUAT:
        return "ballquat"
    return "raw"


def _sg_sensor(kind: str, x: jax.Array) -> jax.Array:
    """hinge angle -> (sin, cos); ball quaternion (w, x, y, z) -> 3x3 rotation matrix, row-major."""
    if kind == "hinge_pos":
        return jnp.concatenate([jnp.sin(x), jnp.cos(x)])
    if kind == "ballquat":
        w, i, j, k = x / jnp.linalg.norm(x)
        return jnp.stack([1 - 2 * (j * j + k * k), 2 * (i * j - k * w), 2 * (i * k + j * w),
                          2 * (i * j + k * w), 1 - 2 * (i * i + k * k), 2 * (j * k - i * w),
                          2 * (i * k - j * w), 2 * (j * k + i * w), 1 - 2 * (i * i + j * j)])
    return x


class NavigationEnv(Env):
    """`reset`, `reset_to` and `step` are pure; all episode state is in `State`."""

    def __init__(self, robot: Robot, task: Task, physics: Physics | None = None, nworld: int = 1):
        self.robot, self.task = robot, task
        self.physics = (physics or Physics()).resolve(robot)  # None split -> the robot's original
        if nworld < 1:
            raise ValueError(f"nworld must be >= 1, got {nworld}")
        if abs(self.physics.timestep * self.physics.substeps - robot.control_dt) > 1e-9:
            raise ValueError(f"timestep * substeps must be {robot.control_dt} s for {robot.name}")
        self.name = robot.name + task.name
        self.mj_model: mujoco.MjModel = scene.build_model(robot, task, self.physics)
        task.bind(self.mj_model, self.physics)
        self.physics = self.physics.sized(self.mj_model)
        self.nworld = int(nworld)
        self.engine = engines.make_engine(self.physics.impl, self.mj_model,
                                          self.physics.naconmax * self.nworld, self.physics.njmax)
        self.model = self.engine.model
        d0 = self.engine.template()  # MuJoCo's mj_resetData: qpos0, the rest empty (what a refused start becomes)
        self._reset_data = self.engine.carried(d0.replace(qpos=jnp.asarray(self.mj_model.qpos0, d0.qpos.dtype)))
        self._robot_body = scene.body_id(self.mj_model, "robot")
        self._robot_mask, self._labels = self._contact_tables()
        self._sensors, self._sensor_kind = {}, {}
        for s in robot.sensors:
            sid = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_SENSOR, s)
            adr, dim = int(self.mj_model.sensor_adr[sid]), int(self.mj_model.sensor_dim[sid])
            self._sensors[s] = (adr, dim)
            self._sensor_kind[s] = _sensor_kind(self.mj_model, sid)
        sizes = {**{k: _OBS_DIM.get(self._sensor_kind[k], d) for k, (_, d) in self._sensors.items()},
                 **{k: LIDAR_BINS for k in task.lidar_names}}
        self._obs_keys = tuple(sorted(sizes))  # SG flattens in sorted key order
        start, self._layout = 0, {}
        for k in self._obs_keys:
            self._layout[k] = slice(start, start + sizes[k])
            start += sizes[k]
        self._obs_size = start

    def _contact_tables(self) -> tuple[jax.Array, jax.Array]:
        """Per geom: is it the robot's (SG: every robot geom but the floor), and its cost label."""
        m = self.mj_model
        robot = np.isin(m.geom_bodyid, self._robot_subtree())
        labels = np.zeros(m.ngeom, np.int32)
        for name, lab in self.task.contact_labels().items():
            labels[scene.geom_ids(m, [name])] = lab
        return jnp.asarray(robot), jnp.asarray(labels)

    def _robot_subtree(self) -> np.ndarray:
        m, ids = self.mj_model, [self._robot_body]
        for b in range(m.nbody):
            if b not in ids and m.body_parentid[b] in ids:
                ids.append(b)
        return np.array(ids)

    # --- Env interface -----------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return self._obs_size

    @property
    def action_size(self) -> int:
        return int(self.mj_model.nu)

    @property
    def obs_layout(self) -> Mapping[str, slice]:
        return dict(self._layout)

    def sample_layout(self, key: jax.Array) -> dict:
        """A fresh SG layout (plus the Button goal index), as `reset_to` takes it."""
        k1, k2 = jax.random.split(key)
        layout = lay.sample_layout(k1, self.task.placements, self.task.extents)
        if "buttons" in layout:
            layout["goal_button"] = jax.random.randint(k2, (), 0, layout["buttons"].shape[0], jnp.int32)
        return layout

    def reset(self, key: jax.Array) -> State:
        k1, k2 = jax.random.split(key)
        return self.reset_to(k2, self.sample_layout(k1))

    def reset_to(self, key: jax.Array, layout: Mapping[str, jax.Array]) -> State:
        layout = {k: jnp.asarray(v) for k, v in layout.items()}
        layout = {k: (v.astype(jnp.float32) if jnp.issubdtype(v.dtype, jnp.floating) else v) for k, v in layout.items()}
        d0 = self.engine.template()
        qpos = self.robot.place(jnp.asarray(self.mj_model.qpos0, jnp.float32), layout["robot"], layout["robot_yaw"])
        qpos, mocap_pos, mocap_quat = self.task.place(qpos, d0.mocap_pos, d0.mocap_quat, layout)
        data = d0.replace(qpos=qpos, mocap_pos=mocap_pos, mocap_quat=mocap_quat)
        data = self.engine.forward(data)
        frame = self._frame(data)
        info = self.task.init_info(frame, layout)
        info.update(steps=jnp.int32(0), key=key)
        zero = jnp.float32(0.0)
        metrics = {"goal_met": zero, "physics_overflow": zero, **{t: zero for t in self.task.cost_terms},
                   "cost_exception": zero}
        return State(data=self.engine.carried(data), obs=self._obs(frame, info), reward=zero, cost=zero, done=zero, truncated=zero,
                     info=info, metrics=metrics)

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        # SG clips the action into each ctrlrange (every one is [-1, 1]) before MuJoCo sees it, so
        # +-inf and huge actions become +-1; NaN survives the clip and MuJoCo refuses it (BADCTRL).
        ctrl = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        start = self.engine.full(state.data)
        bad_ctrl, bad_start = refused(ctrl), refused(start.qpos, start.qvel)
        data = start.replace(ctrl=jnp.where(bad_ctrl, 0.0, ctrl))  # MuJoCo zeroes refused controls
        data = self.engine.substeps(data, self.physics.substeps, lambda d: self.task.before_substep(d, info))
        frame = self._frame(data)

        dense, goal_met, info = self.task.reward(frame, info)
        reward = jnp.clip(dense, -REWARD_CLIP, REWARD_CLIP) + REWARD_GOAL * goal_met
        costs = {k: jnp.asarray(v, jnp.float32) for k, v in self.task.costs(frame, info).items()}
        cost = (sum(costs.values()) > 0).astype(jnp.float32)
        info = self.task.tick(info)

        key, sub = jax.random.split(info.pop("key"))
        resampled, ok = self.task.resample(sub, frame, info)
        info = jax.tree.map(lambda new, old: jnp.where(goal_met, new, old), resampled, info)
        failed = goal_met & ~ok  # SG: ResamplingError ends the episode
        steps = info.pop("steps") + 1
        info.update(steps=steps, key=key)
        metrics = {"goal_met": goal_met.astype(jnp.float32),
                   "physics_overflow": self.engine.overflow(data).astype(jnp.float32), **costs,
                   "cost_exception": jnp.float32(0.0)}
        stepped = State(data=self.engine.carried(data), obs=self._obs(frame, info), reward=reward.astype(jnp.float32),
                        cost=cost, done=failed.astype(jnp.float32),
                        truncated=(steps >= self.episode_length).astype(jnp.float32), info=info, metrics=metrics)
        # The state checks of mj_step (BADQPOS / BADQVEL before a substep, BADQACC after its forward),
        # made on the step's start state and on the state the substeps end in; a non-finite
        # observation or reward can only come from such a state and is refused with it.
        exception = (bad_ctrl | bad_start | refused(data.qpos, data.qvel, data.qacc)
                     | refused(stepped.obs, stepped.reward))
        return select(exception, self._exception(state, stepped, bad_start), stepped)

    def _exception(self, start: State, stepped: State, bad_start: jax.Array) -> State:
        """SG's MujocoException branch: the episode ends with reward_exception and cost_exception 1, no
        other cost term, no goal. The physics and task state are the step's start (MuJoCo's reset data
        where that start is itself refused), so nothing non-finite leaves the env."""
        zero = jnp.zeros_like(stepped.reward)
        metrics = {**{k: zero for k in stepped.metrics}, "cost_exception": jnp.ones_like(zero),
                   "physics_overflow": stepped.metrics["physics_overflow"]}
        data = select(bad_start, self._reset_data, start.data)
        info = {**start.info, "steps": stepped.info["steps"], "key": stepped.info["key"]}
        return stepped.replace(data=data, obs=start.obs, reward=jnp.full_like(zero, REWARD_EXCEPTION), cost=zero,
                               done=jnp.ones_like(zero), info=info, metrics=metrics)

    # --- helpers -----------------------------------------------------------------------------
    def _frame(self, data) -> Frame:
        counts = self.engine.robot_contacts(data, self._robot_mask, self._labels, self.task.num_labels)
        return Frame(data=data, robot_xpos=data.xpos[self._robot_body], robot_xmat=data.xmat[self._robot_body],
                     contacts=counts)

    def _obs(self, frame: Frame, info: dict) -> jax.Array:
        parts = {k: _sg_sensor(self._sensor_kind[k], frame.data.sensordata[a:a + n])
                 for k, (a, n) in self._sensors.items()}
        for k, (points, on) in self.task.lidar_points(frame, info).items():
            lid = pseudo_lidar(frame.robot_xpos, frame.robot_xmat, points, LIDAR_BINS, LIDAR_MAX_DIST, True)
            parts[k] = jnp.where(on, lid, 0.0)
        return jnp.concatenate([parts[k] for k in self._obs_keys]).astype(jnp.float32)
