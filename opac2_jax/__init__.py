"""opac2-jax: OPAC², SAC and TD3 as pure jitted updates over a device replay buffer.

    from opac2_jax.algos import ALGORITHMS           # name -> Algorithm: init / update / act / q_estimate / ...
    from opac2_jax.buffer import Transition           # a batch of transitions
    from opac2_jax.run.flags import TrainConfig          # the run configuration behind train.py

Imports are lazy, so the analysis and plotting tools load without JAX.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "algos": "opac2_jax.algos",
    "buffer": "opac2_jax.buffer",
    "networks": "opac2_jax.networks",
    "config": "opac2_jax.run.flags",
    "loop": "opac2_jax.training.loop",
    "evaluation": "opac2_jax.training.evaluation",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return importlib.import_module(_LAZY[name])
    if name in ("Transition", "ReplayBuffer"):
        return getattr(importlib.import_module("opac2_jax.buffer"), name)
    if name in ("TrainConfig",):
        return getattr(importlib.import_module("opac2_jax.run.flags"), name)
    if name in ("Trainer", "LoopSpec"):
        return getattr(importlib.import_module("opac2_jax.training.loop"), name)
    raise AttributeError(f"module 'opac2_jax' has no attribute {name!r}")


__all__ = sorted(list(_LAZY) + ["Transition", "ReplayBuffer", "TrainConfig", "Trainer", "LoopSpec"])
