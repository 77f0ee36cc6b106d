"""Folding the leading batch axes of an env state into one axis and back.

The loop steps [members, envs] states, and the evaluation lanes [members, slots, lanes] states, in
one vmapped env call over a flat batch. The sizes are always given, never inferred with -1: an
engine's state may hold leaves with a zero-size dimension (MJX's JAX engine keeps empty contact
arrays for a scene without contacts of some kind), whose folded size -1 cannot be solved for.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import jax


def fold(tree: Any, lead: Sequence[int]) -> Any:
    """Every leaf's leading axes `lead` merged into one of size prod(lead)."""
    lead = tuple(int(n) for n in lead)
    size = math.prod(lead)

    def one(x: jax.Array) -> jax.Array:
        if x.shape[:len(lead)] != lead:
            raise ValueError(f"a leaf of shape {x.shape} does not lead with the batch axes {lead}")
        return x.reshape((size,) + x.shape[len(lead):])

    return jax.tree.map(one, tree)


def unfold(tree: Any, lead: Sequence[int]) -> Any:
    """Every leaf's first axis (of size prod(lead)) split into the axes `lead`."""
    lead = tuple(int(n) for n in lead)
    return jax.tree.map(lambda x: x.reshape(lead + x.shape[1:]), tree)
