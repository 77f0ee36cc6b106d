"""Shared fixtures for the algorithm tests: tiny batches and networks with hand-set outputs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from opac2_jax.buffer import Transition

OBS, ACT, B = 3, 2, 8
TINY = (8, 8)  # hidden sizes: small programs compile fast on 2 cores


def make_batch(seed: int = 0, batch: int = B, obs: int = OBS, act: int = ACT) -> Transition:
    """A fixed random batch with some terminated and some truncated rows, and nonzero costs."""
    rng = np.random.default_rng(seed)
    f = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)
    term = np.zeros(batch, np.float32)
    term[1::4] = 1.0
    trunc = np.zeros(batch, np.float32)
    trunc[2::4] = 1.0
    return Transition(
        obs=f(batch, obs), action=jnp.tanh(f(batch, act)), incentive=f(batch),
        cost=jnp.asarray(rng.integers(0, 2, batch), jnp.float32), next_obs=f(batch, obs),
        terminated=jnp.asarray(term), truncated=jnp.asarray(trunc))


def constant_net(params, value):
    """Zero every weight and set the output bias of the last Dense to `value`: the net outputs `value`.

    Works for plain MLP heads and for the stacked Q ensemble (value of shape (num_q, 1)). A
    state-independent `log_std` leaf is left as it is.
    """
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    dense = sorted({int(str(k.key).split("_")[1]) for path, _ in flat for k in path
                    if str(getattr(k, "key", "")).startswith("Dense_")})
    last = f"Dense_{dense[-1]}"

    def set_leaf(path, x):
        names = [str(getattr(k, "key", "")) for k in path]
        if names[-1] == "log_std":
            return x
        if last in names and names[-1] == "bias":
            return jnp.broadcast_to(jnp.asarray(value, x.dtype), x.shape)
        return jnp.zeros_like(x)

    return jax.tree_util.tree_map_with_path(set_leaf, params)


def assert_close(a, b, tol: float = 1e-5) -> None:
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol)
