"""MuJoCo Warp engine on CPU: the same scenes, costs and resets as the JAX engine, and no silent overflow."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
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
    """The Point drives straight into a vase for STEPS steps (world 0) or stays clear of it (world 1).

    The vase sits 6 cm off the robot's line, so the push deflects it to one side; a head-on push is
    an unstable balance whose side float rounding picks, differently in each engine."""
    env = envs_mjx.make("PointGoal2", impl=impl, nworld=N, **options)
    layouts = [_layout(env, 0), _layout(env, 1)]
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


def _layout(env, world: int):
    return parked_layout(env, vases=[(0.35, 0.06)] if world == 0 else [(-1.5, 1.5)])


def _c_push(env) -> tuple[np.ndarray, np.ndarray]:
    """World 0's push in MuJoCo C (float64) on the same compiled scene: SG's step loop."""
    state = jax.jit(env.reset_to)(jax.random.PRNGKey(0), _layout(env, 0))
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = (np.asarray(x) for x in (
        state.data.qpos, state.data.mocap_pos, state.data.mocap_quat))
    mujoco.mj_forward(m, d)
    vase, robot, vases = int(env.task.vase_qpos[0]), [], []
    for _ in range(STEPS):
        d.ctrl[:] = (1.0, 0.0)
        for _ in range(env.physics.substeps):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        robot.append(d.qpos[:2].copy())
        vases.append(d.qpos[vase:vase + 2].copy())
    return np.array(robot), np.array(vases)


CONVERGED = {"iterations": 50, "ls_iterations": 20}  # every engine solves each contact to convergence


@pytest.fixture(scope="module")
def rollouts():
    out = {impl: _push_rollout(impl, **CONVERGED) for impl in ("jax", "warp")}
    return {"c": _c_push(out["jax"][0]), **{impl: r for impl, (_, r) in out.items()}}


def test_warp_pushes_the_vase_like_mujoco_c(rollouts):
    (robot_c, vase_c), (robot_j, vase_j, m_j), (robot_w, vase_w, m_w) = (rollouts[k] for k in ("c", "jax", "warp"))
    assert float(np.abs(vase_c[-1] - vase_c[0]).max()) > 0.2  # the vase is really pushed (25 cm)
    # Same scene and solver settings, 30 steps (0.6 s) of pushing. The robot agrees to < 1 mm in both
    # engines; the sliding vase to 0.7 cm in Warp and 2.0 cm in the JAX engine (docs/fidelity.md, 10).
    np.testing.assert_allclose(np.asarray(robot_w[:, 0]), robot_c, atol=1e-3)
    np.testing.assert_allclose(np.asarray(robot_j[:, 0]), robot_c, atol=1e-3)
    np.testing.assert_allclose(np.asarray(vase_w[:, 0]), vase_c, atol=0.01)
    np.testing.assert_allclose(np.asarray(vase_j[:, 0]), vase_c, atol=0.025)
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
