"""The training loop's own mechanics: auto-reset keeps the real last obs, resets touch the right pytrees."""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.vector import VectorEnv
from opac2_jax.algos import ALGORITHMS
from opac2_jax.training.loop import LoopSpec, Trainer
from opac2_jax.testing.toy_env import ToyPointGoal

SAC = ALGORITHMS["sac"]


def test_vector_env_keeps_final_obs_and_resets():
    env = ToyPointGoal(episode_length=3)
    venv = VectorEnv(env, 2)
    states, keys = venv.reset(jax.random.PRNGKey(0))
    step = jax.jit(venv.step)
    seen = []
    for t in range(3):
        before = np.asarray(states.obs)
        states, keys = step(states, jnp.ones((2, 1)), keys)
        seen.append((before, np.asarray(states.info["final_obs"]), np.asarray(states.obs), np.asarray(states.truncated)))
    before, final, obs, trunc = seen[-1]
    assert trunc.tolist() == [1.0, 1.0]
    np.testing.assert_allclose(final[:, 0], before[:, 0] + 0.1, atol=1e-6)  # the real next obs, moved by +0.1
    assert np.all(obs[:, 0] <= -0.6)  # the new episode starts in [-1, -0.6]
    _, final1, obs1, _ = seen[0]
    np.testing.assert_array_equal(final1, obs1)  # nothing ended: final_obs is obs


def _trainer(reset_every: int) -> Trainer:
    spec = LoopSpec(num_envs=2, utd=1, batch_size=16, buffer_size=256, val_buffer_size=32, val_every=20,
                    initial_steps=0, update_after=0, chunk_iterations=10, reset_every=reset_every)
    return Trainer(ToyPointGoal(), SAC, SAC.Config(hidden=(16, 16)), spec)


def test_reset_reinitialises_networks_not_alpha_or_buffer():
    trainer = _trainer(reset_every=20)
    hp = jax.tree.map(lambda x: jnp.full((1,), x, jnp.float32), SAC.HParams())
    state = trainer.init(jax.random.split(jax.random.PRNGKey(0), 1), hp)
    state, _ = trainer.chunk(state)  # 20 env steps: the reset fires in the last iteration
    after = state.members
    # The same run without resets, for comparison.
    plain = _trainer(reset_every=0)
    ref = plain.init(jax.random.split(jax.random.PRNGKey(0), 1), hp)
    ref, _ = plain.chunk(ref)
    trained = ref.members
    np.testing.assert_array_equal(np.asarray(after.buffer.data.obs), np.asarray(trained.buffer.data.obs))
    # 10 iterations × 2 envs, less iteration 0 whose transitions were routed to the validation buffer.
    assert after.buffer.size.tolist() == trained.buffer.size.tolist() == [18]
    assert after.val_buffer.size.tolist() == [2]
    # α and its optimizer state survive the reset; the networks, targets and Adam moments change.
    np.testing.assert_array_equal(np.asarray(after.train.log_alpha), np.asarray(trained.train.log_alpha))
    for a, b in zip(jax.tree.leaves(after.train.alpha_opt_state), jax.tree.leaves(trained.train.alpha_opt_state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for part in ("params", "target_params", "opt_state"):
        la = jax.tree.leaves(getattr(after.train, part))
        lb = jax.tree.leaves(getattr(trained.train, part))
        assert any(not np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb)), part
    # Fresh Adam moments are zero right after the reset (the reset fires after the last update).
    mu = [np.asarray(x) for x in jax.tree.leaves(after.train.opt_state) if np.asarray(x).dtype == np.float32]
    assert all(np.all(m == 0) for m in mu)


def test_an_iteration_never_copies_a_replay_buffer():
    # A lax.cond that returns a buffer makes XLA copy all of it every iteration (gigabytes on a GPU,
    # most of an iteration's time on a CPU); the buffers must be updated in place.
    capacity = 1000  # a size no other array of the program has
    spec = dataclasses.replace(_trainer(0).spec, buffer_size=capacity, reset_every=40)  # the reset's cond too
    trainer = Trainer(ToyPointGoal(), SAC, SAC.Config(hidden=(16, 16)), spec)
    hp = jax.tree.map(lambda x: jnp.full((2,), x, jnp.float32), SAC.HParams())
    state = trainer.init(jax.random.split(jax.random.PRNGKey(0), 2), hp)
    hlo = trainer.iterations.lower(state, np.int32(0)).compile().as_text()
    copies = [line for line in hlo.splitlines()
              if re.search(rf"= f32\[2,{capacity}(,\d+)?\]\S* copy\(", line)]
    assert copies == [], copies[:3]
    # and the store does write the buffers: one in-place scatter per field
    assert len(re.findall(rf"= f32\[2,{capacity}(?:,\d+)?\]\S* (?:fusion|scatter)\(", hlo)) >= 7
