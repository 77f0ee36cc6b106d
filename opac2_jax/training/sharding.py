"""Spread the member axis (seeds × hyperparameter combinations) over devices with jax.sharding.

Every leaf of `LoopState.members` has the member axis first, so one 1-D mesh and one
`NamedSharding(mesh, P("members"))` place each member's train state, buffers and env states on
its own device; the shared counters are replicated. The chunk stays the same jitted function: XLA
partitions the vmapped member computation along the mesh, and the only traffic inside an
iteration is one all-reduced bit (did any episode end, for the batch-level auto-reset).
Member counts that do not divide the device count are refused (no silent padding).

Under `jax.distributed` (several processes) the mesh spans every process's devices; the state is
built by one jitted init whose outputs are already sharded, so no process ever materialises the
members of another.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from opac2_jax.training import cpu_pool
from opac2_jax.training.config_error import ConfigError


def make_mesh(devices: str, num_members: int) -> Mesh | None:
    """A 1-D mesh over `devices` ("all" or a count), or None for the plain single-device path."""
    available = jax.devices()
    if jax.process_count() > 1 and devices == "1":
        devices = "all"  # several processes always spread the members over all their devices
    if devices == "1":
        return None
    n = len(available) if devices == "all" else _count(devices)
    if n > len(available):
        raise ConfigError(f"--devices {devices}: only {len(available)} device(s) visible")
    if jax.process_count() > 1 and n != len(available):
        raise ConfigError(f"--devices {devices}: under jax.distributed use 'all' ({len(available)} devices "
                          f"over {jax.process_count()} processes)")
    if n == 1:
        return None
    if num_members % n:
        raise ConfigError(f"{num_members} members do not divide over {n} devices; "
                          f"use a member count that is a multiple of {n}, or --devices with a divisor of {num_members}")
    cpu_pool.check(available[:n])
    return Mesh(available[:n], ("members",))


def _count(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(f"--devices must be 'all' or a positive integer, got {text!r}")
    if n <= 0:
        raise ConfigError(f"--devices must be positive, got {n}")
    return n


def state_shardings(abstract_state: Any, mesh: Mesh) -> Any:
    """The sharding of every leaf of a LoopState: members split along the mesh, counters replicated."""
    split = NamedSharding(mesh, P("members"))
    whole = NamedSharding(mesh, P())
    members = jax.tree.map(lambda _: split, abstract_state.members)
    return abstract_state.replace(members=members, step=whole, iteration=whole,
                                  eval_clock=jax.tree.map(lambda _: whole, abstract_state.eval_clock))


def init_state(trainer: Any, keys: Any, hparams: Any, mesh: Mesh | None) -> Any:
    """The freshly initialised LoopState, created in place on the mesh (each member on its device)."""
    if mesh is None:
        return trainer.init(keys, hparams)
    keys, hparams = jax.tree.map(np.asarray, (keys, hparams))  # host values: replicated inputs
    shardings = state_shardings(jax.eval_shape(trainer.init, keys, hparams), mesh)
    return jax.jit(trainer.init, out_shardings=shardings)(keys, hparams)



def iterations_program(trainer: Any, state: Any, mesh: Mesh | None) -> Any:
    """`Trainer.iterations`, jitted so that the state it returns keeps the placement it was given.

    Left to itself, XLA returns zero-size leaves (MJX's empty fields, e.g. `act` of a model with no
    actuator state) replicated, and the compiled program then refuses its own output as input."""
    if mesh is None:
        return trainer.iterations
    return trainer.program(out_shardings=(state_shardings(state, mesh), None))
