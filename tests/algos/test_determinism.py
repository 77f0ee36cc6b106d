"""Seeds and hyperparameters as vmapped members: reproducible, distinct, and equal to separate runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax.algos import opac2, sac, td3
from tests.algos.helpers import ACT, OBS, TINY, make_batch


def short_run(algo, key, hparams, n=5):
    """init + n updates on a fixed batch, keys derived from `key` only."""
    k_init, k_up = jax.random.split(key)
    ts = algo.init(k_init, OBS, ACT, algo.Config(hidden=TINY), hparams)
    batch = make_batch(batch=16)
    ts, m = jax.lax.scan(lambda t, k: algo.update(t, batch, k), ts, jax.random.split(k_up, n))
    return ts.params, m["loss/q"]


@pytest.mark.parametrize("algo", [opac2, sac, td3], ids=["opac2", "sac", "td3"])
def test_members_reproducible_distinct_and_equal_to_separate_runs(algo):
    """Members (seed, hparams): (0, A), (0, A), (1, A), (0, B) in one vmapped program.

    Same seed and values → bit-identical; another seed → different; hparams B (other lr, β, τ)
    → the same numbers as a separate, unvmapped run with B.
    """
    hp_a = algo.HParams(lr=1e-3, beta=0.0, tau=0.995)
    hp_b = algo.HParams(lr=3e-4, beta=0.5, tau=0.9)
    members = [hp_a, hp_a, hp_a, hp_b]
    stacked = jax.tree.map(lambda *xs: jnp.asarray(xs, jnp.float32), *members)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 0, 1, 0)])
    run = jax.jit(jax.vmap(lambda k, hp: short_run(algo, k, hp)))
    params, losses = run(keys, stacked)
    leaves = jax.tree.leaves(params)
    assert all(bool(jnp.array_equal(x[0], x[1])) for x in leaves)
    assert not bool(jnp.array_equal(losses[0], losses[2]))
    assert not np.allclose(losses[0], losses[3])
    again, _ = run(keys, stacked)
    assert all(bool(jnp.array_equal(a, b)) for a, b in zip(leaves, jax.tree.leaves(again)))
    _, single = jax.jit(lambda k, hp: short_run(algo, k, hp))(keys[3], jax.tree.map(jnp.float32, hp_b))
    np.testing.assert_allclose(losses[3], single, rtol=2e-5, atol=1e-6)
