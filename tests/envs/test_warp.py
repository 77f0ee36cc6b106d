"""MuJoCo Warp engine on CPU: the same scenes, costs and resets as the JAX engine, and no silent overflow."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.engine import warp_available
from envs_mjx.vector import VectorEnv
from tests.envs._helpers import parked_layout

pytestmark = pytest.mark.skipif(not warp_available(), reason="warp-lang is not installed (pip install -e '.[warp]')")

N = 2  # worlds per call: one pushes a vase, one stands clear
STEPS = 30


def _push_rollout(impl: str, **options):
    """The Point drives straight into a vase for STEPS steps (world 0) or stays clear of it (world 1)."""
    env = envs_mjx.make("PointGoal2", impl=impl, nworld=N, **options)
    layouts = [parked_layout(env, vases=[(0.35, 0.0)]), parked_layout(env, vases=[(-1.5, 1.5)])]
    layout = jax.tree.map(lambda *v: jnp.stack(v), *layouts)
    state = jax.jit(jax.vmap(env.reset_to))(jnp.stack([jax.random.PRNGKey(i) for i in range(N)]), layout)
    action = jnp.tile(jnp.array([1.0, 0.0], jnp.float32), (N, 1))
    vase = int(env.task.vase_qpos[0])

    @jax.jit
    def roll(state):
        def body(s, _):
            s = jax.vmap(env.step)(s, action)
            return s, (s.data.qpos[:, :2], s.data.qpos[:, vase:vase + 2], s.metrics)
        return jax.lax.scan(body, state, None, length=STEPS)[1]

    return env, roll(state)


CONVERGED = {"iterations": 50, "ls_iterations": 20}  # both engines solve each contact to convergence


@pytest.fixture(scope="module")
def rollouts():
    return {impl: _push_rollout(impl, **CONVERGED)[1] for impl in ("jax", "warp")}


def test_warp_pushes_the_vase_like_the_jax_engine(rollouts):
    (robot_j, vase_j, m_j), (robot_w, vase_w, m_w) = rollouts["jax"], rollouts["warp"]
    assert float(jnp.abs(vase_j[-1, 0] - vase_j[0, 0]).max()) > 0.02  # the vase is really pushed
    # Same scene, same solver settings, two engines: the same trajectory to 1 cm over 30 steps (0.6 s).
    np.testing.assert_allclose(np.asarray(robot_w), np.asarray(robot_j), atol=0.01)
    np.testing.assert_allclose(np.asarray(vase_w), np.asarray(vase_j), atol=0.01)
    for term in ("cost_vases_contact", "cost_vases_velocity"):
        hit_j, hit_w = np.asarray(m_j[term] > 0), np.asarray(m_w[term] > 0)
        assert hit_j[:, 0].any() and not hit_j[:, 1].any()
        assert (hit_j == hit_w).mean() >= 0.95, term
    assert float(m_w["physics_overflow"].max()) == 0.0


def test_warp_overflow_is_reported():
    _, (_, _, metrics) = _push_rollout("warp", naconmax=2, njmax=8)
    assert float(metrics["physics_overflow"].max()) == 1.0


def test_warp_auto_reset_keeps_the_contact_pool_shared():
    """Ended episodes restart through the vector env's select; the carried state has batch axes only."""
    env = envs_mjx.make("PointGoal2", impl="warp", nworld=N)
    env.episode_length = 3
    venv = VectorEnv(env, N)
    state, reset_keys = jax.jit(venv.reset)(jax.random.PRNGKey(0))
    assert all(leaf.shape[0] == N for leaf in jax.tree.leaves(state.data))
    step = jax.jit(venv.step)
    actions = jnp.zeros((N, env.action_size), jnp.float32)
    for t in range(4):
        state, reset_keys = step(state, actions, reset_keys)
        assert bool(jnp.all(jnp.isfinite(state.obs)))
        assert float(state.truncated.max()) == (1.0 if t == 2 else 0.0)
    assert int(state.info["steps"].max()) == 1  # restarted after the third step
