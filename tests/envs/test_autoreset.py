"""The one auto-reset of envs_mjx (`envs_mjx.env.reset_ended`) and the vector env's three modes, on the
toy task (compiles in seconds); the MJX tasks run the same code in test_gym.py and test_rollout.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.env import AutoReset, reset_ended, select
from envs_mjx.vector import VectorEnv
from opac2_jax.testing.toy_env import ToyPointGoal

N, LIMIT = 3, 4


def toy() -> ToyPointGoal:
    return ToyPointGoal(episode_length=LIMIT, terminate_at_goal=False)


def run(mode: str, steps: int, seed: int = 0):
    """`steps` steps of N toy envs at +0.1 per step; the state after each, stacked, and the first state."""
    venv = VectorEnv(toy(), N, mode)
    states, keys = venv.reset(jax.random.PRNGKey(seed))
    step = jax.jit(venv.step)
    out = []
    for _ in range(steps):
        states, keys = step(states, jnp.ones((N, 1)), keys)
        out.append(states)
    return jax.tree.map(lambda *xs: np.stack(xs), *out), venv.reset(jax.random.PRNGKey(seed))[0]


def test_select_broadcasts_the_mask_over_each_leaf():
    mask = jnp.array([True, False])
    new, old = {"a": jnp.ones((2, 3)), "b": jnp.ones(2)}, {"a": jnp.zeros((2, 3)), "b": jnp.zeros(2)}
    picked = select(mask, new, old)
    np.testing.assert_array_equal(picked["a"], [[1, 1, 1], [0, 0, 0]])
    np.testing.assert_array_equal(picked["b"], [1, 0])
    assert float(select(jnp.array(True), jnp.ones(()), jnp.zeros(()))) == 1.0  # one env: mask of shape ()


def test_reset_ended_replaces_only_the_fields_it_is_given():
    env = toy()
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), N))
    moved = states.replace(data={"x": states.data["x"] + 1}, obs=states.obs + 1, reward=jnp.full(N, 5.0))
    mask = jnp.array([True, False, False])
    out = reset_ended(mask, moved, jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(1), N), ("data", "obs"))
    fresh = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), N))
    np.testing.assert_array_equal(out.data["x"], [fresh.data["x"][0], *moved.data["x"][1:]])
    np.testing.assert_array_equal(out.reward, moved.reward)  # not among the fields: kept
    same = reset_ended(jnp.zeros(N, bool), moved, jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(1), N),
                       ("data", "obs"))
    np.testing.assert_array_equal(same.obs, moved.obs)


def test_same_step_returns_the_next_episode_and_the_real_last_obs():
    states, first = run("same_step", LIMIT + 1)
    assert states.truncated[LIMIT - 1].all() and not states.truncated[LIMIT].any()
    np.testing.assert_allclose(states.info["final_obs"][LIMIT - 1, :, 0], first.obs[:, 0] + 0.1 * LIMIT, atol=1e-6)
    assert (states.info["steps"][LIMIT - 1] == 0).all()  # already the new episode
    assert (states.obs[LIMIT - 1, :, 0] <= -0.6).all()
    np.testing.assert_array_equal(states.info["final_obs"][0], states.obs[0])


def test_next_step_resets_one_step_later_from_the_same_keys():
    same, _ = run("same_step", LIMIT + 2)
    nxt, first = run("next_step", LIMIT + 2)
    np.testing.assert_array_equal(nxt.obs[:LIMIT - 1], same.obs[:LIMIT - 1])
    assert nxt.truncated[LIMIT - 1].all() and (nxt.info["steps"][LIMIT - 1] == LIMIT).all()
    np.testing.assert_array_equal(nxt.obs[LIMIT - 1], same.info["final_obs"][LIMIT - 1])  # the ended episode's last
    # the step after: the action is ignored, the new episode's first state (the same layout SAME_STEP drew)
    np.testing.assert_array_equal(nxt.obs[LIMIT], same.obs[LIMIT - 1])
    for field in (nxt.reward, nxt.cost, nxt.done, nxt.truncated, nxt.info["steps"]):
        assert (field[LIMIT] == 0).all()
    np.testing.assert_array_equal(nxt.obs[LIMIT + 1], same.obs[LIMIT])
    np.testing.assert_array_equal(nxt.info["final_obs"], nxt.obs)


def test_disabled_steps_on_and_reset_envs_restarts_a_mask():
    venv = VectorEnv(toy(), N, "disabled")
    states, keys = venv.reset(jax.random.PRNGKey(0))
    for _ in range(LIMIT + 1):
        states, keys2 = venv.step(states, jnp.ones((N, 1)), keys)
        np.testing.assert_array_equal(keys2, keys)
    assert (states.info["steps"] == LIMIT + 1).all()
    mask = jnp.array([False, True, False])
    fresh, keys3 = jax.device_get(jax.jit(venv.reset_envs)(states, keys, mask))
    states, keys = jax.device_get((states, keys))
    np.testing.assert_array_equal(fresh.info["steps"], [LIMIT + 1, 0, LIMIT + 1])
    assert fresh.obs[1, 0] <= -0.6 and fresh.truncated[1] == 0.0
    np.testing.assert_array_equal(fresh.obs[[0, 2]], states.obs[[0, 2]])
    assert not np.array_equal(keys3[1], keys[1]) and np.array_equal(keys3[[0, 2]], keys[[0, 2]])


@pytest.mark.parametrize("mode", ["same_step", "next_step", "disabled"])
def test_step_split_into_inner_and_auto_reset_is_step(mode):
    """The loop's evaluation lanes step the envs themselves and call `auto_reset`: the same states."""
    venv = VectorEnv(toy(), N, mode)
    states, keys = venv.reset(jax.random.PRNGKey(0))
    split_states, split_keys = states, keys
    for _ in range(LIMIT + 2):
        states, keys = venv.step(states, jnp.ones((N, 1)), keys)
        inner = venv.inner(split_states)
        stepped = jax.vmap(venv.env.step)(inner, jnp.ones((N, 1)))
        split_states, split_keys = venv.auto_reset(stepped, split_keys, before=inner)
        for a, b in zip(jax.tree.leaves((states, keys)), jax.tree.leaves((split_states, split_keys))):
            np.testing.assert_array_equal(a, b)
    if mode == "next_step":
        with pytest.raises(ValueError, match="needs before="):
            venv.auto_reset(stepped, split_keys)


def test_unknown_mode_names_the_valid_ones():
    with pytest.raises(ValueError, match="valid: same_step, next_step, disabled"):
        VectorEnv(toy(), N, "sometimes")


def test_auto_reset_unbatched_agrees_with_vmapped():
    """AutoReset's reset is a lax.cond: a real branch for one env, a select under vmap; the same states."""
    auto = AutoReset(toy())
    state = auto.reset(jax.random.PRNGKey(3))
    batch = jax.vmap(auto.reset)(jnp.stack([jax.random.PRNGKey(3)] * 2))
    one, many = jax.jit(auto.step), jax.jit(jax.vmap(auto.step))
    for _ in range(LIMIT + 1):
        state, batch = one(state, jnp.ones(1)), many(batch, jnp.ones((2, 1)))
        for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(batch)):
            np.testing.assert_array_equal(a, b[0])
