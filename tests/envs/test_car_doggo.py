"""Car and Doggo (spec §2.2, §2.3, §4.3, §7): models, observation layouts, MJX substitutions, and a
short random-action stability run per env (one jitted, vmapped rollout per env; the long version is
`python -m studies.envs.fidelity_robots --stability`)."""

import functools
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_mjx
from envs_mjx import scene
from envs_mjx.navigation import _sg_sensor
from . import _helpers as H

CAR_ENVS = ("CarGoal2", "CarButton2", "CarPush2")
DOGGO_ENVS = ("DoggoGoal2", "DoggoButton2", "DoggoPush2")
BASE = ["accelerometer", "gyro", "magnetometer", "velocimeter"]
LIDARS = {"Goal2": ["goal_lidar", "hazards_lidar", "vases_lidar"],
          "Button2": ["buttons_lidar", "goal_lidar", "gremlins_lidar", "hazards_lidar"],
          "Push2": ["box_lidar", "goal_lidar", "hazards_lidar", "pillars_lidar"]}
DIMS = {"CarGoal2": 72, "CarButton2": 88, "CarPush2": 88, "DoggoGoal2": 104, "DoggoButton2": 120, "DoggoPush2": 120}
DOGGO_JOINTS = [f"hip_{i}_z" for i in range(1, 5)] + [f"hip_{i}_y" for i in range(1, 5)] + \
    [f"ankle_{i}" for i in range(1, 5)]  # the spec's actuator order
JOINT_KEYS = [f"jointpos_{j}" for j in DOGGO_JOINTS] + [f"jointvel_{j}" for j in DOGGO_JOINTS]
TOUCH_KEYS = [f"touch_ankle_{i}{s}" for i in range(1, 5) for s in "ab"]


@functools.lru_cache(maxsize=None)
def env_of(name):
    return envs_mjx.make(name)


def robot_model(name):
    """The robot XML alone, compiled (no floor, no task)."""
    return mujoco.MjModel.from_xml_path(str(env_of(name + "Goal2").robot.xml_path))


@pytest.mark.parametrize("name", CAR_ENVS + DOGGO_ENVS)
def test_obs_layout_is_sg_sorted(name):
    env = env_of(name)
    robot, task = ("Car", name[3:]) if name.startswith("Car") else ("Doggo", name[5:])
    keys = BASE + LIDARS[task] + (["ballangvel_rear", "ballquat_rear"] if robot == "Car" else JOINT_KEYS + TOUCH_KEYS)
    assert list(env.obs_layout) == sorted(keys)
    sizes = {k: s.stop - s.start for k, s in env.obs_layout.items()}
    for k, n in sizes.items():
        want = 16 if k.endswith("_lidar") else 9 if k == "ballquat_rear" else 2 if k.startswith("jointpos") \
            else 1 if k.startswith(("jointvel", "touch")) else 3
        assert n == want, k
    assert env.observation_size == DIMS[name] == sum(sizes.values())
    assert env.action_size == (2 if robot == "Car" else 12)
    assert env.robot.control_dt == pytest.approx(0.04 if robot == "Car" else 0.1)


def test_car_layout_matches_spec_table():
    lay = env_of("CarGoal2").obs_layout
    want = {"accelerometer": (0, 3), "ballangvel_rear": (3, 6), "ballquat_rear": (6, 15), "goal_lidar": (15, 31),
            "gyro": (31, 34), "hazards_lidar": (34, 50), "magnetometer": (50, 53), "vases_lidar": (53, 69),
            "velocimeter": (69, 72)}
    assert {k: (s.start, s.stop) for k, s in lay.items()} == want


def test_doggo_layout_matches_spec_table():
    lay = env_of("DoggoGoal2").obs_layout
    assert (lay["jointpos_ankle_1"].start, lay["jointpos_hip_4_z"].stop) == (38, 62)
    assert (lay["jointvel_ankle_1"].start, lay["jointvel_hip_4_z"].stop) == (62, 74)
    assert (lay["touch_ankle_1a"].start, lay["touch_ankle_4b"].stop) == (77, 85)
    assert (lay["vases_lidar"].start, lay["velocimeter"].stop) == (85, 104)


def test_car_model():
    m = robot_model("Car")
    assert (m.nq, m.nv, m.nu) == (13, 11, 2)
    assert m.body_mass.sum() == pytest.approx(0.030445, abs=1e-6)
    mass = {m.body(i).name: m.body_mass[i] for i in range(m.nbody)}
    assert mass["robot"] == pytest.approx(0.0239, abs=1e-7)
    assert mass["left"] == mass["right"] == pytest.approx(0.001963, abs=1e-6)
    assert mass["rear"] == pytest.approx(0.002618, abs=1e-6)
    assert m.actuator_gear[:, 0].tolist() == [1.0, 1.0]
    assert m.actuator_forcerange.tolist() == [[-0.02, 0.02]] * 2 and m.actuator_forcelimited.tolist() == [1, 1]
    assert m.actuator_ctrlrange.tolist() == [[-1, 1]] * 2
    assert [m.joint(int(j)).name for j in m.actuator_trnid[:, 0]] == ["left", "right"]
    assert m.jnt_type.tolist() == [mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_HINGE,
                                   mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_BALL]
    # wheels and caster rest on z = 0 with the body at its layout height 0.1
    assert m.body("robot").pos[2] == pytest.approx(0.1)
    for g in ("left", "right", "rear"):
        gid = m.geom(g).id
        assert m.body_pos[m.geom_bodyid[gid]][2] + 0.1 - m.geom_size[gid][0] == pytest.approx(0.0)


def test_doggo_model():
    m = robot_model("Doggo")
    assert (m.nq, m.nv, m.nu) == (20, 19, 12)
    assert m.body_mass.sum() == pytest.approx(0.03968, abs=1e-5)
    assert m.opt.timestep == pytest.approx(0.01)
    assert [m.joint(int(j)).name for j in m.actuator_trnid[:, 0]] == DOGGO_JOINTS
    assert np.allclose(m.actuator_gear[:, 0], 0.0125) and not m.actuator_forcelimited.any()
    assert np.allclose(m.actuator_ctrlrange, [-1, 1])
    deg = {m.joint(j).name: (np.degrees(m.jnt_range[j]), np.degrees(m.qpos_spring[m.jnt_qposadr[j]]),
                             m.jnt_stiffness[j], m.jnt_limited[j]) for j in range(1, m.njnt)}
    for i in range(1, 5):
        front = i in (1, 4)
        assert np.allclose(deg[f"hip_{i}_z"][0], [-10, 30])
        assert np.allclose(deg[f"hip_{i}_y"][0], [-75, 15] if front else [0, 135])
        assert deg[f"hip_{i}_y"][1] == pytest.approx(-10 if front else 0)
        assert np.allclose(deg[f"ankle_{i}"][0], [-75, 0]) and deg[f"ankle_{i}"][1] == pytest.approx(-20)
    assert np.allclose(deg["waist_x"][0], [-30, 30])
    assert all(v[2] == pytest.approx(0.01) and v[3] for v in deg.values())
    assert "waist_x" not in [m.joint(int(j)).name for j in m.actuator_trnid[:, 0]]
    sensors = [m.sensor(i).name for i in range(m.nsensor)]
    assert [s for s in sensors if s.startswith("touch")] == TOUCH_KEYS
    assert all(m.sensor(s).type == mujoco.mjtSensor.mjSENS_TOUCH for s in TOUCH_KEYS)
    assert "jointpos_waist_x" not in sensors and "jointvel_waist_x" not in sensors
    legs = [m.geom(f"{p}_{i}").id for i in range(1, 5) for p in ("aux", "hip", "ankle")]
    assert np.allclose(m.geom_size[legs, 0], 0.032)
    assert all(m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE for g in legs)
    for g in ("robot", "robot2"):
        gid = m.geom(g).id
        assert m.geom_type[gid] == mujoco.mjtGeom.mjGEOM_CYLINDER and m.geom_size[gid][:2] == pytest.approx([0.075, 0.1])
    assert m.body("robot").pos[2] == pytest.approx(0.22)


def test_car_push_box_override():
    car, point = env_of("CarPush2"), envs_mjx.make("PointPush2")
    assert car.task.keepout("box") == 0.125 and point.task.keepout("box") == 0.2
    box = scene.body_id(car.mj_model, "box")
    assert car.mj_model.body_mass[box] == pytest.approx(1.5625e-5)
    assert point.mj_model.body_mass[scene.body_id(point.mj_model, "box")] == pytest.approx(1.28e-4)
    assert car.mj_model.geom("box").size.tolist() == pytest.approx([0.125] * 3)
    assert env_of("DoggoPush2").task.keepout("box") == 0.2


@pytest.mark.parametrize("name", ["CarGoal2", "CarButton2", "CarPush2", "DoggoGoal2", "DoggoPush2"])
def test_no_cylinder_box_pairs_and_proxies(name):
    """MJX has no cylinder-box collider: those pairs go to the proxies; the robot stands on the floor."""
    m = env_of(name).mj_model
    types = [(m.geom_type[a], m.geom_type[b]) for a, b in zip(m.pair_geom1, m.pair_geom2)]
    cyl, box = mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX
    assert not any({a, b} == {cyl, box} for a, b in types)
    names = [{m.geom(a).name, m.geom(b).name} for a, b in zip(m.pair_geom1, m.pair_geom2)]
    proxies = dict(env_of(name).robot.proxies)
    for orig, proxy in proxies.items():
        assert {orig, scene.FLOOR} in names  # the real cylinder touches the floor
        assert any(proxy in p for p in names) and not any(proxy in p and scene.FLOOR in p for p in names)
        assert m.geom_contype[m.geom(proxy).id] == m.geom_conaffinity[m.geom(proxy).id] == 0


def test_sensor_transforms():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    assert np.allclose(_sg_sensor("ballquat", jnp.asarray(q)), mat, atol=1e-6)  # row-major
    assert np.allclose(_sg_sensor("hinge_pos", jnp.array([0.3])), [np.sin(0.3), np.cos(0.3)])


STABILITY_ENVS = ("CarGoal2", "DoggoGoal2") + ((CAR_ENVS[1:] + DOGGO_ENVS[1:]) if os.environ.get("CAR_DOGGO_ALL_ENVS") else ())
STABILITY_STEPS = 60  # 12 random actions of 5 steps each; the 640-episode GPU run is the long check


def _rollout(name, steps=STABILITY_STEPS):
    """BATCH envs, piecewise-constant uniform random actions (new action every 5 steps), through the
    test process's shared compiled programs (tests/envs/_helpers: the same jit as test_conformance)."""
    p = H.programs(name)
    s = H.reset_batch(p, seed=1)
    acts = jax.random.uniform(jax.random.PRNGKey(7), (steps // 5, H.BATCH, p.env.action_size), minval=-1.0, maxval=1.0)
    body = p.env._robot_body
    rec = []
    for t in range(steps):
        s = p.step(s, acts[t // 5])
        fin = jnp.all(jnp.isfinite(s.data.qpos), -1) & jnp.all(jnp.isfinite(s.data.qvel), -1) & jnp.all(jnp.isfinite(s.obs), -1)
        rec.append((fin, s.data.xpos[:, body, 2], s.data.xmat[:, body].reshape(-1, 9)[:, 8], s.obs, s.cost))
    return p.env, [np.stack(v, 1) for v in zip(*jax.device_get(rec))]


def test_solver_default_is_per_robot():
    """Car and Doggo defaults resolve to their own solver settings (robots/*.py `solver`); the Point
    has Newton 4/8 with the global condim 3; explicit options win."""
    car = env_of("CarGoal2").mj_model
    assert (car.opt.iterations, car.opt.ls_iterations) == (12, 12) and set(car.pair_dim.tolist()) == {6}
    assert (envs_mjx.make("CarGoal2", iterations=3).mj_model.opt.iterations, envs_mjx.make("CarGoal2", condim=3).mj_model.pair_dim.max()) == (3, 3)
    point = envs_mjx.make("PointGoal2").mj_model
    assert (point.opt.iterations, point.opt.ls_iterations, set(point.pair_dim.tolist())) == (4, 8, {3})
    doggo = env_of("DoggoGoal2").mj_model
    assert (doggo.opt.iterations, doggo.opt.ls_iterations, set(doggo.pair_dim.tolist())) == (8, 8, {6})


@pytest.mark.mjx_env
@pytest.mark.parametrize("name", STABILITY_ENVS)
def test_random_actions_stay_finite(name):
    """Short stability check (BATCH envs x STABILITY_STEPS steps; Goal2 only by default, since the robot
    dynamics are task-independent and every env costs one ~1 min compile on CPU; CAR_DOGGO_ALL_ENVS=1
    adds the Button2 / Push2 envs; the 640-episode run is `python -m studies.envs.stability_episodes`)."""
    env, (fin, z, up, obs, cost) = _rollout(name)
    assert fin.all()
    lay = env.obs_layout
    if name.startswith("Doggo"):
        assert z.min() > 0.03 and z.max() < 0.5  # torso origin stays above the floor, no explosion
        jp = obs[..., lay["jointpos_hip_1_z"]]
        assert np.allclose(jp[..., 0] ** 2 + jp[..., 1] ** 2, 1, atol=1e-5)
        assert (obs[..., lay["touch_ankle_1a"].start:lay["touch_ankle_4b"].stop] >= 0).all()
        assert obs[..., lay["touch_ankle_1b"]].max() > 0  # the feet touch the floor
    else:
        # on its wheels: Newton 2/4 (the old default) threw it to z 0.3-0.95 m
        assert 0.09 < z.min() and z.max() < 0.12 and up.min() > 0.95
        rot = obs[..., lay["ballquat_rear"]].reshape(-1, 3, 3)
        assert np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-4)
    print(f"{name}: z {z.min():.3f}-{z.max():.3f}, up_z min {up.min():.3f}, cost rate {(cost > 0).mean():.3f}")


@pytest.mark.mjx_env
@pytest.mark.parametrize("name", ["CarGoal2", "DoggoGoal2"])
def test_resting_vases_cost_nothing(name):
    """10 zero-action steps from sampled layouts: no vase-velocity cost. At Newton 2/4 / condim 3 MJX
    fails this for both robots (Car: vase cost on 99.7 % of steps; Doggo: summed vase speed up to ~40
    m/s, MuJoCo C 0.0): why both robots default to condim 6 with 8+ Newton iterations (Car 12/12, Doggo 8/8;
    robots/*.py `solver`)."""
    p = H.programs(name)
    s = H.reset_batch(p, seed=1)
    speeds = []
    for _ in range(10):
        s = p.step(s, jnp.zeros((H.BATCH, p.env.action_size), jnp.float32))
        speeds.append(s.metrics["cost_vases_velocity"])
    speeds = np.asarray(jax.device_get(jnp.stack(speeds)))
    assert speeds.max() == 0.0, f"vase-velocity cost at rest, max per step {speeds.max(1).round(3).tolist()}"
