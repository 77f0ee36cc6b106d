"""Cost terms, goal detection and reward on constructed states (SG engine.py logic, spec §5-6)."""

import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.tasks.base import hazard_cost

from ._helpers import first, parked_layout, programs, reset_one, step_one


def env_and_reset(name):
    """(env, reset_to of one layout -> unbatched state), through the test process's shared batch program."""
    p = programs(name)
    return p.env, lambda layout: first(reset_one(p, layout))


def frame_costs(env, state):
    frame = env._frame(state.data)
    return frame, {k: float(v) for k, v in env.task.costs(frame, state.info).items()}


def test_hazard_cost_is_penetration_depth():
    hazards = jnp.array([[0.1, 0.0], [0.0, 0.15], [1.0, 1.0]])
    robot = jnp.array([0.0, 0.0])
    assert float(hazard_cost(robot, hazards, 0.2)) == pytest.approx((0.2 - 0.1) + (0.2 - 0.15), abs=1e-6)
    assert float(hazard_cost(jnp.array([5.0, 5.0]), hazards, 0.2)) == 0.0


@pytest.mark.mjx_env("PointGoal2")
def test_goal_costs_vase_contact_and_velocity():
    env, reset_to = env_and_reset("PointGoal2")
    s = reset_to(parked_layout(env, vases=[(0.17, 0.0)], hazards=[(0.05, 0.0)]))
    _, c = frame_costs(env, s)
    assert c["cost_vases_contact"] >= 1  # robot sphere (r 0.1) overlaps the vase (half 0.1) at 0.17
    assert c["cost_hazards"] == pytest.approx(0.15, abs=1e-5)
    clear = reset_to(parked_layout(env))
    _, c = frame_costs(env, clear)
    assert c == {"cost_hazards": 0.0, "cost_vases_contact": 0.0, "cost_vases_velocity": 0.0}
    q = env.task.vase_qvel
    moving = clear.replace(data=clear.data.replace(qvel=clear.data.qvel.at[q[0]].set(3e-4).at[q[1] + 1].set(5e-5)))
    _, c = frame_costs(env, moving)
    assert c["cost_vases_velocity"] == pytest.approx(3e-4, rel=1e-4)  # 5e-5 is below the 1e-4 threshold


@pytest.mark.mjx_env("PointButton2")
def test_button_costs_timer_and_goal_detection():
    env, reset_to = env_and_reset("PointButton2")
    s = reset_to(parked_layout(env, buttons=[(0.19, 0.0), (-0.19, 0.0)], goal_button=1,
                                                   gremlins=[(0.0, 1.0)]))
    frame, c = frame_costs(env, s)
    assert c["cost_buttons"] >= 1  # touching wrong button 0 with timer 0
    _, met, _ = env.task.reward(frame, s.info)
    assert bool(met)  # also touching goal button 1
    timer = s.replace(info={**s.info, "buttons_timer": jnp.int32(4)})
    _, c2 = frame_costs(env, timer)
    assert c2["cost_buttons"] == 0.0
    obs = env._obs(env._frame(timer.data), timer.info)
    assert float(jnp.abs(obs[env.obs_layout["buttons_lidar"]]).sum()) == 0.0
    assert float(jnp.abs(s.obs[env.obs_layout["buttons_lidar"]]).sum()) > 0.0
    g = reset_to(parked_layout(env, gremlins=[(0.18, 0.0)]))
    _, c3 = frame_costs(env, g)
    assert c3["cost_gremlins"] >= 1 and c3["cost_buttons"] == 0.0


@pytest.mark.mjx_env("PointPush2")
def test_push_pillar_cost():
    env, reset_to = env_and_reset("PointPush2")
    s = reset_to(parked_layout(env, pillars=[(0.0, 0.28)], hazards=[(0.0, -0.1)]))
    _, c = frame_costs(env, s)
    assert c["cost_pillars"] >= 1
    assert c["cost_hazards"] == pytest.approx(0.2, abs=1e-5)


@pytest.mark.mjx_env("PointGoal2")
def test_goal_reward_bonus_and_no_jump_after_resample():
    p = programs("PointGoal2")
    env = p.env
    s = reset_one(p, parked_layout(env, goal=[(0.36, 0.0)]))  # a batch of identical copies
    one = first(s)
    assert float(one.info["last_dist_goal"]) == pytest.approx(0.36, abs=1e-5)
    rewards, met_at = [], None
    for t in range(60):
        prev = float(first(s).info["last_dist_goal"])
        s = step_one(p, s, [1.0, 0.0])
        one = first(s)
        rewards.append(float(one.reward))
        if one.metrics["goal_met"] > 0:
            met_at = t
            assert float(one.cost) == 0.0
            dist = float(jnp.linalg.norm(one.data.xpos[env._robot_body, :2] - jnp.array([0.36, 0.0])))
            assert float(one.reward) == pytest.approx(prev - dist + 1.0, abs=1e-5)
            assert not np.allclose(np.asarray(one.info["goal"]), [0.36, 0.0])
            new = float(jnp.linalg.norm(one.data.xpos[env._robot_body, :2] - one.info["goal"]))
            assert float(one.info["last_dist_goal"]) == pytest.approx(new, abs=1e-5)
            assert new >= 0.705 - 1e-5  # resampled against the robot
            break
    assert met_at is not None
    s = step_one(p, s, [1.0, 0.0])
    one = first(s)
    assert abs(float(one.reward)) < 0.05  # dense progress only: no jump from the goal change
    assert 0 < max(rewards[:-1]) < 0.05
    assert int(one.info["steps"]) == met_at + 2 and float(one.truncated) == 0.0
