"""The diagnostics' estimators on hand-made data: MC returns, the Q error, validation TD statistics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax import buffer as buffer_lib
from opac2_jax.training.evaluation import discounted_returns, validation_td


def test_discounted_returns_hand_episode():
    r = jnp.array([[1.0], [0.0], [2.0], [-1.0]])
    d = jnp.zeros_like(r)
    g = np.asarray(discounted_returns(r, d, 0.5))[:, 0]
    # G3 = -1, G2 = 2 - 0.5, G1 = 0 + 0.5 * 1.5, G0 = 1 + 0.5 * 0.75
    np.testing.assert_allclose(g, [1.375, 0.75, 1.5, -1.0])


def test_discounted_returns_stop_at_termination():
    r = jnp.array([[1.0, 1.0], [1.0, 1.0], [5.0, 5.0]])
    d = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])  # env 0 terminates at t=1
    g = np.asarray(discounted_returns(r, d, 0.9))
    np.testing.assert_allclose(g[:, 0], [1.0 + 0.9 * 1.0, 1.0, 5.0])
    np.testing.assert_allclose(g[:, 1], [1.0 + 0.9 * (1.0 + 0.9 * 5.0), 1.0 + 0.9 * 5.0, 5.0])


class _FixedCritic:
    """A stand-in algorithm whose TD error is a fixed function of the stored transition."""

    @staticmethod
    def td_error(train, batch, key):
        return batch.incentive - 2.0 * batch.cost


def test_validation_td_on_a_fixed_critic():
    n = 64
    buf = buffer_lib.init(n, 3, 1)
    inc = jnp.arange(n, dtype=jnp.float32) / n
    cost = (jnp.arange(n) % 2).astype(jnp.float32)
    tr = buffer_lib.Transition(obs=jnp.zeros((n, 3)), action=jnp.zeros((n, 1)), incentive=inc, cost=cost,
                               next_obs=jnp.zeros((n, 3)), terminated=jnp.zeros(n), truncated=jnp.zeros(n))
    buf = buffer_lib.add(buf, tr)
    out = validation_td(_FixedCritic, None, buf, jax.random.PRNGKey(0), batch_size=32, num_batches=4)
    # Recompute with the same sampling the function uses.
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    deltas = []
    for k in keys:
        k_s, _ = jax.random.split(k)
        b = buffer_lib.sample(buf, k_s, 32)
        deltas.append(np.asarray(b.incentive - 2.0 * b.cost))
    delta = np.concatenate(deltas)
    assert float(out["diag/td_val_mean"]) == pytest.approx(delta.mean(), rel=1e-5)
    assert float(out["diag/td_val_var"]) == pytest.approx((delta ** 2).mean(), rel=1e-5)
    assert float(out["diag/td_val_sq_var"]) == pytest.approx((delta ** 2).var(), rel=1e-4)


def test_validation_td_waits_for_data():
    buf = buffer_lib.init(16, 3, 1)
    out = validation_td(_FixedCritic, None, buf, jax.random.PRNGKey(0), batch_size=8)
    assert all(np.isnan(float(v)) for v in out.values())


class _ScriptedAlgo:
    """Acts with the toy env's optimal script and claims Q(s, a) = 1 everywhere."""

    env = None
    deterministic_eval = False  # scored on its stochastic episodes, as OPAC² is

    @classmethod
    def act(cls, train, obs, key, deterministic):
        return cls.env.scripted_action(obs)

    @staticmethod
    def q_estimate(train, obs, action):
        return {"q": jnp.ones(obs.shape[:-1])}

    @staticmethod
    def td_error(train, batch, key):
        return jnp.zeros(batch.incentive.shape)


def test_q_error_against_mc_returns_on_the_toy_env():
    from types import SimpleNamespace

    from opac2_jax.training.evaluation import Evaluator
    from opac2_jax.testing.toy_env import ToyPointGoal

    env = ToyPointGoal(episode_length=20, terminate_at_goal=False)
    _ScriptedAlgo.env = env
    ev = Evaluator(env, _ScriptedAlgo, episodes=2, q_error_horizon=10, batch_size=4)
    train = SimpleNamespace(hparams=SimpleNamespace(beta=jnp.float32(0.5), gamma=jnp.float32(0.9)))
    out = ev._member(train, buffer_lib.init(8, 3, 1), jax.random.PRNGKey(3))
    # The same episodes by hand: rewards r = i - 0.5 c, discounted returns, first 10 steps scored.
    k_reset, _, _ = jax.random.split(jax.random.PRNGKey(3), 3)
    states = jax.vmap(env.reset)(jax.random.split(k_reset, 4))
    rewards = []
    for _ in range(20):
        states = jax.vmap(env.step)(states, env.scripted_action(states.obs))
        rewards.append(np.asarray(states.reward - 0.5 * states.cost))
    rewards = np.stack(rewards)
    g = np.zeros_like(rewards)
    acc = np.zeros(4)
    for t in reversed(range(20)):
        acc = rewards[t] + 0.9 * acc
        g[t] = acc
    stochastic = g[:10, :2]  # OPAC² is scored on its stochastic episodes (the first half)
    assert float(out["diag/mc_return"]) == pytest.approx(stochastic.mean(), rel=1e-5)
    assert float(out["diag/q_error"]) == pytest.approx((1.0 - stochastic).mean(), rel=1e-5)
    assert float(out["diag/q_error_norm"]) == pytest.approx((1.0 - stochastic).mean() / np.abs(stochastic).mean(),
                                                            rel=1e-5)
    assert float(out["eval/reward"]) == pytest.approx(rewards[:, :2].sum(0).mean(), rel=1e-5)
    assert float(out["eval/length"]) == 20.0
