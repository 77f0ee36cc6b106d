"""jit + vmap rollouts: 8 envs x 500 steps with no NaN, determinism, truncation, auto-reset.

The rollouts step the test process's shared batched program (tests/envs/_helpers.py: one compiled
`vmap(step)` per env, batch 8, also used by the conformance and task tests) in a Python loop; the
determinism check runs the same rollout a second time from the same key.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx.env import AutoReset

from ._helpers import BATCH, first, keys, programs, reset_batch

N, T = BATCH, 500
T_DET = 100  # steps of the determinism re-run


def rollout(p, seed, steps=T):
    """`steps` steps of BATCH envs from vmap(env.reset)(keys(seed)) with random actions; host arrays."""
    state = first_state = reset_batch(p, seed)
    acts = jax.random.uniform(jax.random.PRNGKey(1000 + seed), (T, N, p.env.action_size), minval=-1, maxval=1)
    obs, rew, cost, met, ended, qpos = [], [], [], [], [], []
    for t in range(steps):
        state = p.step(state, acts[t])
        obs.append(state.obs)
        rew.append(state.reward)
        cost.append(state.cost)
        met.append(state.metrics["goal_met"])
        ended.append(state.done + state.truncated)
        qpos.append(state.data.qpos)
    stack = lambda xs: np.asarray(jnp.stack(xs))  # noqa: E731
    return state, first_state, (stack(obs), stack(rew), stack(cost), stack(met), stack(ended), stack(qpos))


@pytest.mark.mjx_env
@pytest.mark.parametrize("name", ["PointGoal2", "PointButton2", "PointPush2"])
def test_vmapped_rollout_finite_and_deterministic(name):
    p = programs(name)
    env = p.env
    final, first_state, (obs, rew, cost, met, ended, qpos) = rollout(p, 0)
    assert obs.shape == (T, N, env.observation_size) and obs.dtype == np.float32
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    assert bool(jnp.isfinite(final.data.qpos).all()) and bool(jnp.isfinite(final.data.qvel).all())
    assert set(np.unique(cost)) <= {0.0, 1.0}
    assert np.abs(rew).max() <= 11.0
    assert np.all(np.asarray(final.info["steps"]) == T) and not ended.any()
    assert float(first_state.cost.sum()) == 0.0 and float(first_state.reward.sum()) == 0.0  # keepouts
    # robots actually move
    assert float(jnp.abs(final.data.qpos[:, :2] - first_state.data.qpos[:, :2]).max()) > 0.05
    assert not np.array_equal(obs[:, 0], obs[:, 1])  # per-env keys differ
    # determinism: the same key gives bit-identical rollouts (the first T_DET steps of a second run
    # of the same program: reset, layouts, actions, physics; bounded to keep the suite's runtime)
    _, _, (obs2, rew2, cost2, met2, _, qpos2) = rollout(p, 0, T_DET)
    np.testing.assert_array_equal(obs[:T_DET], obs2)
    np.testing.assert_array_equal(rew[:T_DET], rew2)
    np.testing.assert_array_equal(cost[:T_DET], cost2)
    np.testing.assert_array_equal(met[:T_DET], met2)
    np.testing.assert_array_equal(qpos[:T_DET], qpos2)


@pytest.mark.mjx_env("PointGoal2")
def test_truncation_and_auto_reset():
    """AutoReset inside jit: the env that hits the time limit is reset in place, the others step on."""
    p = programs("PointGoal2")
    env = p.env
    auto = AutoReset(env)
    step = jax.jit(jax.vmap(auto.step))  # the one program compiled here (step + reset + select)
    # AutoReset.reset = env.reset + final_obs + reset_key. Built from the shared reset program (a
    # jitted auto.reset would be another ~50 s compile of forward); its structure is checked by tracing.
    s = reset_batch(p, 5)
    s = s.replace(info={**s.info, "final_obs": s.obs, "reset_key": jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys(5))})
    traced = jax.eval_shape(jax.vmap(auto.reset), keys(5))
    assert jax.tree.structure(traced) == jax.tree.structure(s)
    assert all(jax.tree.leaves(jax.tree.map(lambda a, b: (a.shape, a.dtype) == (b.shape, b.dtype), traced, s)))
    steps = jnp.full((N,), 10, jnp.int32).at[0].set(env.episode_length - 1)
    s = s.replace(info={**s.info, "steps": steps})
    s2 = step(s, jnp.zeros((N, env.action_size)))
    trunc, done = np.asarray(s2.truncated), np.asarray(s2.done)
    assert trunc[0] == 1.0 and done[0] == 0.0  # truncation, kept apart from termination
    assert (trunc[1:] == 0).all() and (done == 0).all()
    assert int(s2.info["steps"][0]) == 0 and (np.asarray(s2.info["steps"][1:]) == 11).all()  # env 0: new episode
    assert not np.array_equal(np.asarray(s2.obs[0]), np.asarray(s2.info["final_obs"][0]))
    np.testing.assert_array_equal(np.asarray(s2.obs[1:]), np.asarray(s2.info["final_obs"][1:]))
    # the ended episode's last observation is the plain step's observation
    plain = p.step(s.replace(info={k: v for k, v in s.info.items() if k not in ("final_obs", "reset_key")}),
                   jnp.zeros((N, env.action_size)))
    np.testing.assert_allclose(np.asarray(s2.info["final_obs"]), np.asarray(plain.obs), atol=1e-6)
    # the new episode starts at a fresh layout, at rest
    assert float(jnp.abs(first(s2).data.qvel).max()) == 0.0
    assert not np.allclose(np.asarray(s2.data.qpos[0, :2]), np.asarray(s.data.qpos[0, :2]))
