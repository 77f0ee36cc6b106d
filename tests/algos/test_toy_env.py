"""The toy env follows the envs_mjx State/Env contract: termination, truncation, cost, final_obs."""

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.env import AutoReset
from opac2_jax.testing.toy_env import ToyPointGoal


def test_scripted_policy_terminates_at_goal_through_hazard():
    env = ToyPointGoal()
    st = env.reset(jax.random.PRNGKey(0))
    assert st.obs.shape == (env.observation_size,) and st.obs.dtype == jnp.float32
    costs, done_at = 0.0, None
    for t in range(env.episode_length):
        st = env.step(st, env.scripted_action(st.obs))
        costs += float(st.cost)
        if float(st.done):
            done_at = t
            break
    assert done_at is not None and float(st.metrics["goal_met"]) == 1.0 and float(st.truncated) == 0.0
    assert 2.0 <= costs <= 3.0  # crossing the 0.2-wide hazard at 0.1 per step
    assert abs(float(st.reward)) <= env.goal_radius


def test_truncation_is_not_termination_and_final_obs_is_real():
    env = AutoReset(ToyPointGoal(episode_length=5))
    st = env.reset(jax.random.PRNGKey(1))
    step = jax.jit(env.step)
    for _ in range(5):
        prev = st
        st = step(st, jnp.zeros((1,)))
    assert float(st.truncated) == 1.0 and float(st.done) == 0.0
    np.testing.assert_allclose(st.info["final_obs"], prev.obs)  # standing still: last obs = previous obs
    assert int(st.info["steps"]) == 0  # the new episode has begun
