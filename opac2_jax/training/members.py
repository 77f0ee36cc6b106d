"""The members axis of a packed program: each task's block is a run of consecutive members.

One place for the block bounds and for cutting a pytree into blocks and joining it again, shared by
the loop, the separate evaluation and the evaluation lanes.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp


def block_slices(counts: Sequence[int]) -> tuple[tuple[int, int], ...]:
    """[start, stop) of each block of `counts` consecutive members."""
    bounds = [0]
    for n in counts:
        bounds.append(bounds[-1] + n)
    return tuple(zip(bounds[:-1], bounds[1:]))


def rows(tree: Any, start: int, stop: int) -> Any:
    """Members [start, stop) of every leaf."""
    return jax.tree.map(lambda x: x[start:stop], tree)


def concat(trees: Sequence[Any]) -> Any:
    """Blocks' pytrees of one structure joined along the members axis, in block order."""
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)
