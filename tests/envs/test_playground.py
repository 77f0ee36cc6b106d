"""The tasks through MuJoCo Playground's Brax wrapper and Brax's PPO and SAC (the `playground` extra).

The wrappers' bookkeeping (time limits, termination, auto-reset, metrics; Playground's and
envs_mjx.playground's own) is checked on the toy task, which compiles in seconds. Brax PPO trains PointGoal2 for one short iteration and reports its cost,
and one env of every other robot and task is traced through the wrapper without compiling (tracing
one costs 20-80 s on a 2-core CPU, so not all nine).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("mujoco_playground", reason="needs the playground extra: pip install -e '.[playground]'")
pytest.importorskip("brax", reason="needs the playground extra: pip install -e '.[playground]'")

from brax.training.agents.ppo import networks as ppo_networks  # noqa: E402
from brax.training.agents.ppo import train as ppo  # noqa: E402
from brax.training.agents.sac import networks as sac_networks  # noqa: E402
from brax.training.agents.sac import train as sac  # noqa: E402
from mujoco_playground import wrapper  # noqa: E402

import envs_mjx  # noqa: E402
from envs_mjx import playground  # noqa: E402
from envs_mjx.playground import PlaygroundEnv  # noqa: E402
from opac2_jax.testing.toy_env import ToyPointGoal  # noqa: E402

NUM_ENVS = 3


def _toy_rollout(toy: ToyPointGoal, steps: int, scripted: bool, wrap=wrapper.wrap_for_brax_training):
    """`steps` wrapped steps of NUM_ENVS toy envs; returns the stacked states after each step."""
    env = wrap(PlaygroundEnv(toy), episode_length=toy.episode_length)

    def body(carry, key):
        state = carry
        act = toy.scripted_action(state.obs) if scripted else jax.random.uniform(key, (NUM_ENVS, 1), minval=-1.0)
        state = env.step(state, act)
        return state, state

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        first = env.reset(jax.random.split(k0, NUM_ENVS))
        return first, jax.lax.scan(body, first, jax.random.split(k1, steps))[1]

    return run(jax.random.PRNGKey(0))


def test_time_limit_is_truncation_not_termination():
    first, states = _toy_rollout(ToyPointGoal(episode_length=7, terminate_at_goal=False), 21, scripted=False)
    limit = (np.arange(1, 22) % 7 == 0).astype(np.float32)[:, None] * np.ones(NUM_ENVS)
    np.testing.assert_array_equal(states.info["truncation"], limit)  # the wrapper's count
    np.testing.assert_array_equal(states.info["time_out"], limit)  # the env's own count agrees
    np.testing.assert_array_equal(states.done, limit)
    # after each limit the next episode starts from the cached first state, task state included
    inner_steps = np.asarray(states.data.info["steps"])
    np.testing.assert_array_equal(inner_steps, (np.arange(1, 22) % 7)[:, None] * np.ones(NUM_ENVS, int))
    np.testing.assert_array_equal(states.obs[6], first.obs)


def test_envs_mjx_wrapper_draws_a_fresh_start_for_every_episode():
    first, states = _toy_rollout(ToyPointGoal(episode_length=7, terminate_at_goal=False), 21, scripted=False,
                                 wrap=playground.wrap_for_brax_training)
    limit = (np.arange(1, 22) % 7 == 0).astype(np.float32)[:, None] * np.ones(NUM_ENVS)
    np.testing.assert_array_equal(states.info["truncation"], limit)  # 1 exactly at the limit, never zeroed
    np.testing.assert_array_equal(states.info["time_out"], limit)
    np.testing.assert_array_equal(states.done, limit)
    np.testing.assert_array_equal(np.asarray(states.data.info["steps"]), (np.arange(1, 22) % 7)[:, None] * np.ones(NUM_ENVS, int))
    np.testing.assert_array_equal(np.asarray(states.info["steps"]), np.where(limit > 0, 7, np.arange(1, 22)[:, None] % 7))
    # the toy's "layout" is its start position: one per episode, different for each episode of each env
    starts = np.stack([np.asarray(first.data.data["x"]), *(np.asarray(states.data.data["x"][t]) for t in (6, 13))])
    assert all(len(set(starts[:, i])) == 3 for i in range(NUM_ENVS)), starts
    assert np.all((starts >= -1.0) & (starts <= -0.6))  # each a fresh reset, inside the start interval
    np.testing.assert_array_equal(np.asarray(states.obs[6]), np.asarray(jax.vmap(ToyPointGoal()._obs)(starts[1])))
    summed = np.asarray(states.info["episode_metrics"]["cost_hazards"])  # episode sums start again at 0
    np.testing.assert_allclose(summed[7], np.asarray(states.metrics["cost_hazards"])[7])


def test_envs_mjx_wrapper_refuses_domain_randomization():
    with pytest.raises(ValueError, match="randomization_fn"):
        playground.wrap_for_brax_training(PlaygroundEnv(ToyPointGoal()), randomization_fn=lambda m: (m, None))


def test_termination_is_done_without_truncation():
    _, states = _toy_rollout(ToyPointGoal(episode_length=50), 30, scripted=True)
    reached = np.asarray(states.metrics["goal_met"])
    assert reached.sum(0).min() >= 1  # every env reached the goal at least once
    np.testing.assert_array_equal(states.done, reached)
    assert not np.asarray(states.info["truncation"]).any()
    assert not np.asarray(states.info["time_out"]).any()


def test_cost_reaches_metrics_and_episode_sums():
    _, states = _toy_rollout(ToyPointGoal(episode_length=50), 30, scripted=True)
    assert {"cost", "cost_hazards", "goal_met"} <= set(states.metrics)
    cost = np.asarray(states.metrics["cost"])
    assert cost.sum() > 0  # the scripted path crosses the hazard
    np.testing.assert_array_equal(cost, np.asarray(states.data.cost))
    first_end = int(np.argmax(np.asarray(states.done)[:, 0]))
    summed = np.asarray(states.info["episode_metrics"]["cost"])[first_end, 0]
    assert summed == cost[: first_end + 1, 0].sum()


@pytest.mark.parametrize("name", ["PointButton2", "CarPush2", "DoggoGoal2"])
def test_every_env_traces_through_the_wrapper(name):
    inner = envs_mjx.make(name)
    env = wrapper.wrap_for_brax_training(PlaygroundEnv(inner), episode_length=1000, action_repeat=1)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    state = jax.eval_shape(env.reset, keys)
    stepped = jax.eval_shape(env.step, state, jnp.zeros((2, env.action_size)))
    assert env.observation_size == inner.observation_size and env.action_size == inner.action_size
    assert stepped.obs.shape == (2, inner.observation_size)
    assert {"cost", "goal_met", *inner.task.cost_terms} <= set(stepped.metrics)
    assert stepped.info["truncation"].shape == (2,)
    # reset and step give the same pytree, shapes and dtypes, as the wrapper's scans require
    assert jax.tree.structure(stepped) == jax.tree.structure(state)
    shapes = lambda t: jax.tree.map(lambda x: (x.shape, x.dtype), t)  # noqa: E731
    assert shapes(stepped) == shapes(state)


def test_a_refused_step_ends_the_episode_through_the_wrapper():
    """A NaN action in env 0: done with reward -10 and `cost_exception` 1 in the metrics, then a fresh
    episode with finite observations; env 1 steps on."""
    env = playground.wrap_for_brax_training(PlaygroundEnv(envs_mjx.make("PointGoal2")), episode_length=1000)
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    state = step(state, jnp.array([[jnp.nan, 0.0], [0.0, 0.0]]))
    np.testing.assert_array_equal(np.asarray(state.done), [1.0, 0.0])
    np.testing.assert_array_equal(np.asarray(state.reward)[0], -10.0)
    np.testing.assert_array_equal(np.asarray(state.metrics["cost_exception"]), [1.0, 0.0])
    assert np.asarray(state.metrics["cost"])[0] == 0.0 and np.asarray(state.info["truncation"])[0] == 0.0
    assert np.isfinite(np.asarray(state.obs)).all()
    np.testing.assert_array_equal(np.asarray(state.data.info["steps"]), [0, 1])  # env 0 starts again
    state = step(state, jnp.zeros((2, 2)))
    assert np.isfinite(np.asarray(state.obs)).all() and not np.asarray(state.done).any()


def test_brax_ppo_trains_pointgoal2():
    env = PlaygroundEnv(envs_mjx.make("PointGoal2"))
    nets = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(8,),
                             value_hidden_layer_sizes=(8,))
    _, params, metrics = ppo.train(
        env, num_timesteps=40, episode_length=1000, wrap_env_fn=playground.wrap_for_brax_training,
        num_envs=4, batch_size=4, num_minibatches=2, unroll_length=5, num_updates_per_batch=1,
        num_evals=1, num_eval_envs=2, network_factory=nets, seed=0)
    for key in ("eval/episode_reward", "eval/episode_cost", "eval/episode_cost_hazards",
                "eval/episode_cost_vases_contact", "training/total_loss"):
        assert np.isfinite(metrics[key]), key
    assert metrics["eval/avg_episode_length"] == 1000
    assert metrics["eval/episode_cost"] >= 0
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(params))


def test_brax_sac_trains_through_the_adapter():
    nets = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=(8,))
    _, params, metrics = sac.train(
        PlaygroundEnv(ToyPointGoal()), num_timesteps=256, episode_length=50,
        wrap_env_fn=wrapper.wrap_for_brax_training, num_envs=4, num_eval_envs=4, batch_size=16,
        min_replay_size=32, max_replay_size=512, num_evals=2, network_factory=nets, seed=0)
    for key in ("eval/episode_reward", "eval/episode_cost", "training/critic_loss"):
        assert np.isfinite(metrics[key]), key
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(params))
