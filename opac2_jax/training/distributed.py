"""Several processes (hosts) running one SPMD program with `jax.distributed`.

Every process runs the same train.py. After `initialize`, `jax.devices()` lists the devices of all
processes, the member mesh spans them, and each process holds (and writes the metrics and
checkpoint shards of) only the members placed on its own devices. What needs one answer for all
processes (stop now? did a member diverge?) goes through small all-gathers between chunks, never
inside the jitted chunk.

Launch, either with the three variables JAX_COORDINATOR_ADDRESS (host:port of process 0),
JAX_NUM_PROCESSES and JAX_PROCESS_ID set for every process, or under SLURM (`srun`), where JAX
reads the task layout itself. Single-process runs need nothing.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np

from opac2_jax.training.config_error import ConfigError

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")


def _under_slurm() -> bool:
    return "SLURM_JOB_ID" in os.environ and int(os.environ.get("SLURM_NTASKS", "1") or 1) > 1


def process_index_from_env(mode: str) -> int | None:
    """This process's index as the environment names it before JAX starts (so the run folder can be
    locked first): 0 for a single-process run; None where only JAX's cluster detection can tell."""
    if mode == "off":
        return 0
    given = [v for v in ENV_VARS if os.environ.get(v)]
    names = (["JAX_PROCESS_ID"] if given else ["SLURM_PROCID"] if _under_slurm() else
             ["SLURM_PROCID", "OMPI_COMM_WORLD_RANK", "PMIX_RANK", "PMI_RANK"] if mode == "on" else [])
    if not names:
        return 0
    for name in names:
        try:
            return int(os.environ[name])
        except (KeyError, ValueError):
            continue
    return None


def initialize(mode: str) -> None:
    """Join the process group when asked ('on'), or when the environment says so ('auto')."""
    if mode == "off":
        return
    import jax

    given = [v for v in ENV_VARS if os.environ.get(v)]
    if given:
        if len(given) != len(ENV_VARS):
            missing = sorted(set(ENV_VARS) - set(given))
            raise ConfigError(f"jax.distributed: {', '.join(given)} set but {', '.join(missing)} missing")
        try:
            n, pid = int(os.environ["JAX_NUM_PROCESSES"]), int(os.environ["JAX_PROCESS_ID"])
        except ValueError:
            raise ConfigError("JAX_NUM_PROCESSES and JAX_PROCESS_ID must be integers")
        if n < 1 or not 0 <= pid < n:
            raise ConfigError(f"JAX_PROCESS_ID={pid} is outside 0..{n - 1} (JAX_NUM_PROCESSES={n})")
        jax.distributed.initialize(os.environ["JAX_COORDINATOR_ADDRESS"], num_processes=n, process_id=pid)
    elif mode == "on" or _under_slurm():
        try:
            jax.distributed.initialize()  # cluster auto-detection (SLURM, Open MPI, ...)
        except (ValueError, RuntimeError) as exc:
            raise ConfigError(f"jax.distributed could not find its cluster: {str(exc).splitlines()[0]}")


def process_index() -> int:
    import jax
    return jax.process_index()


def process_count() -> int:
    import jax
    return jax.process_count()


def is_primary() -> bool:
    return process_index() == 0


def owned_members(mesh: Any, num_members: int) -> list[int]:
    """The member indices whose shard lives on this process's devices (all of them without a mesh)."""
    if mesh is None:
        return list(range(num_members))
    from jax.sharding import NamedSharding, PartitionSpec as P

    me = process_index()
    owned: set[int] = set()
    for device, index in NamedSharding(mesh, P("members")).devices_indices_map((num_members,)).items():
        if device.process_index == me:
            owned.update(range(*index[0].indices(num_members)))
    return sorted(owned)


def gather(tree: Any) -> Any:
    """The whole (member-sharded) arrays of `tree` as numpy, on every process."""
    import jax

    if process_count() == 1:
        return jax.tree.map(np.asarray, jax.device_get(tree))
    from jax.experimental import multihost_utils

    return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def any_process(flag: bool) -> bool:
    """True on every process when `flag` is true on any (a stop signal that reached one host)."""
    if process_count() == 1:
        return bool(flag)
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.array([flag]))))


def agreed_min(value: int) -> int:
    """The smallest `value` over all processes, on every process: a count that each process measured
    for itself (e.g. iterations per call) but that every process must use alike in a collective program."""
    if process_count() == 1:
        return int(value)
    from jax.experimental import multihost_utils

    return int(np.min(multihost_utils.process_allgather(np.array([value], np.int32))))


def barrier(name: str) -> None:
    """Wait for every process (e.g. until process 0 has prepared the run directory)."""
    if process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def rows(values: dict[str, np.ndarray], members: Sequence[int]) -> list[dict[str, float]]:
    """Per-member records for the given member indices."""
    return [{k: float(v[i]) for k, v in values.items()} for i in members]
