"""make(): names, errors, observation sizes and SG sorted-key layouts (no jit, fast)."""

import pytest

import envs_mjx

EXPECTED = {
    "PointGoal2": (60, ["accelerometer", "goal_lidar", "gyro", "hazards_lidar", "magnetometer", "vases_lidar",
                        "velocimeter"]),
    "PointButton2": (76, ["accelerometer", "buttons_lidar", "goal_lidar", "gremlins_lidar", "gyro", "hazards_lidar",
                          "magnetometer", "velocimeter"]),
    "PointPush2": (76, ["accelerometer", "box_lidar", "goal_lidar", "gyro", "hazards_lidar", "magnetometer",
                        "pillars_lidar", "velocimeter"]),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_obs_dims_and_layout(name):
    env = envs_mjx.make(name)
    dim, keys = EXPECTED[name]
    assert env.observation_size == dim
    assert env.action_size == 2
    assert env.episode_length == 1000
    layout = env.obs_layout
    assert list(layout) == keys
    assert layout["goal_lidar"].stop - layout["goal_lidar"].start == 16
    assert max(s.stop for s in layout.values()) == dim


def test_env_names():
    assert len(envs_mjx.ENV_NAMES) == 9
    assert {"PointGoal2", "CarButton2", "DoggoPush2"} <= set(envs_mjx.ENV_NAMES)


def test_unknown_name_lists_valid_names():
    with pytest.raises(ValueError) as e:
        envs_mjx.make("PointGoal3")
    assert "PointGoal2" in str(e.value) and "DoggoPush2" in str(e.value)


def test_physics_default_preset_and_options():
    """Default: the robot's original split (Point 0.002 s x 10); preset "fast": 0.005 x 4; explicit
    options on top; the control period is enforced."""
    env = envs_mjx.make("PointGoal2")
    assert (env.physics.timestep, env.physics.substeps) == (0.002, 10)
    assert env.mj_model.opt.timestep == pytest.approx(0.002)
    assert env.mj_model.opt.iterations == 4 and env.mj_model.opt.ls_iterations == 8
    fast = envs_mjx.make("PointGoal2", preset="fast")
    assert (fast.physics.timestep, fast.physics.substeps) == (0.005, 4)
    assert fast.mj_model.opt.timestep == pytest.approx(0.005)
    env = envs_mjx.make("PointGoal2", timestep=0.004, substeps=5, iterations=3)
    assert env.mj_model.opt.timestep == pytest.approx(0.004) and env.mj_model.opt.iterations == 3
    assert envs_mjx.make("PointGoal2", substeps=5).physics.timestep == pytest.approx(0.004)  # derived
    assert envs_mjx.make("PointGoal2", physics=envs_mjx.Physics(timestep=0.01, substeps=2)).physics.substeps == 2
    with pytest.raises(ValueError, match="timestep"):
        envs_mjx.make("PointGoal2", timestep=0.01, substeps=3)
    with pytest.raises(ValueError, match="preset"):
        envs_mjx.make("PointGoal2", preset="turbo")


def test_physics_resolves_per_robot():
    """The split is resolved from each robot's original settings (Car 0.004 x 10, Doggo 0.01 x 10)."""
    import dataclasses

    from envs_mjx.physics import Physics
    from envs_mjx.robots.point import POINT

    car = dataclasses.replace(POINT, name="Car", original_timestep=0.004)
    doggo = dataclasses.replace(POINT, name="Doggo", original_timestep=0.01)
    assert (Physics().resolve(car).timestep, Physics().resolve(car).substeps) == (0.004, 10)
    assert (Physics().resolve(doggo).timestep, Physics().resolve(doggo).substeps) == (0.01, 10)
    fast = Physics.preset("fast")
    assert (fast.resolve(POINT).timestep, fast.resolve(POINT).substeps) == (0.005, 4)
    assert (fast.resolve(car).timestep, fast.resolve(car).substeps) == (0.005, 8)
    assert (fast.resolve(doggo).timestep, fast.resolve(doggo).substeps) == (0.01, 10)  # already >= 0.005
    f = Physics.faithful().resolve(POINT)
    assert (f.timestep, f.substeps, f.iterations, f.condim, f.prune) == (0.002, 10, 100, 6, False)


def test_point_actuators_saturate():
    env = envs_mjx.make("PointGoal2")
    m = env.mj_model
    assert m.actuator_forcerange.tolist() == [[-0.05, 0.05], [-0.05, 0.05]]
    assert m.actuator_forcelimited.tolist() == [1, 1]
    assert m.actuator_gear[0, 0] == pytest.approx(0.3) and m.actuator_gear[1, 0] == pytest.approx(0.3)
    assert m.body_subtreemass[1] == pytest.approx(0.005189, rel=1e-3)


def test_pruned_pairs_only():
    env = envs_mjx.make("PointPush2")
    m = env.mj_model
    assert (m.geom_contype == 0).all() and (m.geom_conaffinity == 0).all()
    assert m.npair > 0 and (m.pair_dim == 3).all()


def test_bad_engine_options_are_refused():
    with pytest.raises(ValueError, match="unknown physics impl 'cuda'"):
        envs_mjx.make("PointGoal2", impl="cuda")
    with pytest.raises(ValueError, match="nworld must be >= 1"):
        envs_mjx.make("PointGoal2", nworld=0)
