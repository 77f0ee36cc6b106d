"""Replay buffer: wrap-around, size, sampling range and shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax import buffer as buffer_lib
from opac2_jax.buffer import Transition


def rows(start: int, n: int, obs: int = 2, act: int = 1) -> Transition:
    """n transitions whose every field encodes its global row number."""
    ids = jnp.arange(start, start + n, dtype=jnp.float32)
    return Transition(obs=jnp.tile(ids[:, None], (1, obs)), action=jnp.tile(ids[:, None], (1, act)),
                      incentive=ids, cost=ids, next_obs=jnp.tile(ids[:, None] + 0.5, (1, obs)),
                      terminated=ids, truncated=ids)


def test_init_shapes_and_dtypes():
    buf = buffer_lib.init(5, 3, 2)
    assert buf.capacity == 5
    assert buf.data.obs.shape == (5, 3) and buf.data.action.shape == (5, 2)
    assert buf.data.incentive.shape == (5,)
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(buf.data))
    assert int(buf.size) == 0 and int(buf.index) == 0


def test_add_wraps_with_modular_indices():
    add = jax.jit(buffer_lib.add)
    buf = buffer_lib.init(5, 2, 1)
    buf = add(buf, rows(0, 3))
    assert int(buf.size) == 3 and int(buf.index) == 3
    buf = add(buf, rows(3, 4))  # rows 3, 4 fill the end; rows 5, 6 overwrite slots 0, 1
    assert int(buf.size) == 5 and int(buf.index) == 2
    np.testing.assert_array_equal(np.asarray(buf.data.incentive), [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(np.asarray(buf.data.next_obs[:, 0]), [5.5, 6.5, 2.5, 3.5, 4.5])
    buf = add(buf, rows(7, 5))  # exactly one capacity: everything replaced, index unchanged
    np.testing.assert_array_equal(np.asarray(buf.data.incentive), [10, 11, 7, 8, 9])
    assert int(buf.index) == 2 and int(buf.size) == 5


def test_add_with_keep_false_leaves_the_buffer_as_it_was():
    add = jax.jit(buffer_lib.add)
    buf = add(buffer_lib.init(5, 2, 1), rows(0, 4), True)
    kept = add(buf, rows(10, 3), jnp.asarray(False))  # a traced flag, as the loop passes it
    for a, b in zip(jax.tree.leaves(kept), jax.tree.leaves(buf)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    written = add(buf, rows(10, 3), jnp.asarray(True))  # the same call taking the rows: 10, 11, 12 go to rows 4, 0, 1
    assert np.asarray(written.data.incentive).tolist() == [11.0, 12.0, 2.0, 3.0, 10.0]
    assert int(written.size) == 5 and int(written.index) == 2


def test_add_rejects_more_rows_than_capacity():
    with pytest.raises(ValueError):
        buffer_lib.add(buffer_lib.init(3, 2, 1), rows(0, 4))


def test_sample_uniform_over_filled_part_with_replacement():
    buf = buffer_lib.add(buffer_lib.init(100, 2, 1), rows(0, 7))
    batch = jax.jit(buffer_lib.sample, static_argnums=2)(buf, jax.random.PRNGKey(0), 4000)
    assert batch.obs.shape == (4000, 2) and batch.action.shape == (4000, 1) and batch.cost.shape == (4000,)
    ids = np.asarray(batch.incentive)
    assert ids.min() >= 0 and ids.max() <= 6  # never the empty rows
    counts = np.bincount(ids.astype(int), minlength=7)
    assert counts.min() > 4000 / 7 * 0.8 and counts.max() < 4000 / 7 * 1.2
    # rows stay consistent across fields
    np.testing.assert_array_equal(np.asarray(batch.next_obs[:, 0]), ids + 0.5)
    # a batch larger than the filled part is fine: sampling is with replacement
    small = buffer_lib.sample(buf, jax.random.PRNGKey(1), 50)
    assert len(np.unique(np.asarray(small.incentive))) <= 7


def test_buffer_vmaps_over_members():
    bufs = jax.vmap(lambda _: buffer_lib.init(4, 2, 1))(jnp.arange(3))
    tr = jax.vmap(lambda k: rows(0, 2))(jnp.arange(3))
    bufs = jax.vmap(buffer_lib.add)(bufs, tr)
    assert bufs.data.obs.shape == (3, 4, 2)
    np.testing.assert_array_equal(np.asarray(bufs.size), [2, 2, 2])
    out = jax.vmap(lambda b, k: buffer_lib.sample(b, k, 5))(bufs, jax.random.split(jax.random.PRNGKey(0), 3))
    assert out.obs.shape == (3, 5, 2)
