"""A step MuJoCo would refuse ends the episode as Safety Gym's MujocoException branch does (docs/fidelity.md
section 12): reward -10, `cost_exception` 1, no other cost term, done; nothing non-finite leaves the env.

Every env runs one batch through the shared compiled programs of its group (tests/envs/_helpers.py):
each row of the batch is one case, all from one layout."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx.engine import warp_available
from envs_mjx.navigation import MJMAXVAL, REWARD_EXCEPTION, refused
from . import _helpers as H

NAN, NAN_ONE, INF, HUGE, NEG, QVEL, QVEL_NAN, ONE = range(8)  # the rows of the batch
REFUSED = (NAN, NAN_ONE, QVEL, QVEL_NAN)


def _cases(states, action_size: int) -> tuple:
    """The batch's actions, and its states with the unstable rows' robot velocity set."""
    a = np.zeros((H.BATCH, action_size), np.float32)
    a[NAN], a[NAN_ONE, 0], a[INF], a[HUGE], a[ONE] = np.nan, np.nan, np.inf, 1e12, 1.0
    a[NEG, ::2], a[NEG, 1::2] = -np.inf, -1e12
    data = states.data
    qvel = data.qvel.at[QVEL, 0].set(1e12).at[QVEL_NAN, 0].set(jnp.nan)
    return jnp.asarray(a), states.replace(data=data.replace(qvel=qvel))


def _finite(tree) -> bool:
    return all(bool(np.isfinite(np.asarray(x)).all()) for x in jax.tree.leaves(tree)
               if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating))


def _check(start, out, refused_rows, clipped_rows, one_row) -> None:
    """The refused rows end as SG's exception branch; the clipped rows step as the +-1 action does."""
    r = np.zeros(out.reward.shape[0], bool)
    r[list(refused_rows)] = True
    np.testing.assert_array_equal(np.asarray(out.metrics["cost_exception"]) > 0, r)
    np.testing.assert_array_equal(np.asarray(out.done) > 0, r)
    np.testing.assert_array_equal(np.asarray(out.reward)[r], REWARD_EXCEPTION)
    for k, v in out.metrics.items():
        if k not in ("cost_exception", "physics_overflow"):
            assert not np.asarray(v)[r].any(), k  # no other cost term, no goal
    assert not np.asarray(out.cost)[r].any()
    np.testing.assert_array_equal(np.asarray(out.obs)[r], np.asarray(start.obs)[r])  # the step's start
    assert _finite((out.obs, out.reward, out.cost, out.metrics, out.info))
    for q in ("qpos", "qvel", "qacc"):
        assert bool(np.isfinite(np.asarray(getattr(out.data, q))).all()), q
    for row in clipped_rows:  # SG clips the action first: +inf and 1e12 are the +1 action
        np.testing.assert_array_equal(np.asarray(out.obs[row]), np.asarray(out.obs[one_row]))


@pytest.mark.parametrize("values, expected", [((0.5, -1e10), False), ((1e10 * 1.001,), True), ((np.inf,), True),
                                              ((-np.inf,), True), ((np.nan,), True), ((0.0, np.nan), True)])
def test_refused_is_mujocos_bound(values, expected):
    assert MJMAXVAL == 1e10
    assert bool(refused(jnp.asarray(values, jnp.float32))) is expected


@pytest.mark.mjx_env
@pytest.mark.parametrize("name", ["PointGoal2", "CarGoal2", "DoggoGoal2"])
def test_refused_step_ends_the_episode_and_stays_finite(name):
    p = H.programs(name)
    same = jnp.stack([jax.random.PRNGKey(3)] * H.BATCH)  # one layout in every row
    actions, start = _cases(H.reset_from_keys(p, same), p.env.action_size)
    out = p.step(start, actions)
    _check(start, out, REFUSED, (INF, HUGE), ONE)
    assert not bool(np.asarray(out.done)[NEG]) and _finite(out.obs[NEG])
    # The refused start velocity came back as MuJoCo's reset data; the others as the step's start.
    np.testing.assert_array_equal(np.asarray(out.data.qpos[QVEL_NAN]), np.asarray(p.env.mj_model.qpos0, np.float32))
    np.testing.assert_array_equal(np.asarray(out.data.qpos[NAN]), np.asarray(start.data.qpos[NAN]))
    # Nothing is poisoned: the rows whose control was refused step on as ordinary envs.
    again = p.step(out, jnp.zeros_like(actions))
    assert not np.asarray(again.metrics["cost_exception"])[[NAN, NAN_ONE, ONE]].any()
    assert _finite((again.obs, again.reward))


@pytest.mark.skipif(not warp_available(), reason="warp-lang is not installed (pip install -e '.[warp]')")
def test_refused_step_under_warp():
    rows = 4  # NaN control, a start velocity of 1e12, the 1e12 action, the +1 action
    env = envs_mjx.make("PointGoal2", impl="warp", nworld=rows)
    start = jax.jit(jax.vmap(env.reset))(jnp.stack([jax.random.PRNGKey(3)] * rows))
    start = start.replace(data=start.data.replace(public={**start.data.public,
                                                          "qvel": start.data.qvel.at[1, 0].set(1e12)}))
    actions = jnp.asarray([[np.nan, 0.0], [0.0, 0.0], [1e12, 1e12], [1.0, 1.0]], jnp.float32)
    step = jax.jit(jax.vmap(env.step))
    out = step(start, actions)
    assert env.engine.name == "warp"
    _check(start, out, (0, 1), (2,), 3)
    assert not bool(np.asarray(out.done)[2])
    again = step(out, jnp.zeros_like(actions))
    assert not np.asarray(again.metrics["cost_exception"])[[0, 2, 3]].any() and _finite(again.obs)
