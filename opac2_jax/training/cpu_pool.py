"""Size XLA:CPU's thread pool so that several host devices cannot starve it.

Every CPU device runs its part of a sharded program on one shared pool, sized to the cores by
default. jaxlib's LAPACK kernels (the Cholesky of MJX's Newton solver, in every env reset and
step) split their batch into tasks on that same pool and block their thread until the tasks are
done. With as many devices as pool threads, every thread can sit in such a wait while the tasks
it waits for queue behind it: the process stops at 0% CPU forever. A pool with threads to spare
beyond one blocked thread per device always has one left to run the queued tasks.

The pool is sized once, when the CPU backend starts, from the NPROC variable; `ensure` sets it
before that, and `check` refuses a mesh whose pool was already too small.
"""

from __future__ import annotations

import os
import re

from opac2_jax.training.config_error import ConfigError

_FORCED = re.compile(r"--xla_force_host_platform_device_count=(\d+)")


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def host_devices() -> int:
    """The CPU device count the backend will start with (XLA_FLAGS or JAX_NUM_CPU_DEVICES), 1 if unset."""
    counts = [int(m) for m in _FORCED.findall(os.environ.get("XLA_FLAGS", ""))]
    env = os.environ.get("JAX_NUM_CPU_DEVICES", "")
    if env.strip().lstrip("-").isdigit():
        counts.append(int(env))
    return max([1] + counts)


def needed(devices: int) -> int:
    """Threads that keep the pool live: the cores, plus two per device that may block in a wait."""
    return _cores() + 2 * devices


def pool_size() -> int:
    """The thread count the CPU backend uses (NPROC when set, else the cores)."""
    value = os.environ.get("NPROC", "")
    return int(value) if value.isdigit() and int(value) > 0 else _cores()


def _backend_started() -> bool:
    import sys
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge
    return xla_bridge.backends_are_initialized()


def ensure() -> None:
    """Before the CPU backend starts: enlarge its pool when several host devices are forced.

    Once the backend runs, NPROC no longer matters and is left alone (`check` then judges the pool)."""
    devices = host_devices()
    if devices > 1 and "NPROC" not in os.environ and not _backend_started():
        os.environ["NPROC"] = str(needed(devices))


def check(devices: list) -> None:
    """Refuse a CPU mesh whose pool has no thread to spare beyond one per device (it would hang)."""
    cpu = [d for d in devices if d.platform == "cpu"]
    if len(cpu) > 1 and pool_size() <= len(cpu):
        raise ConfigError(f"the XLA:CPU thread pool has {pool_size()} threads for {len(cpu)} devices and can "
                          f"deadlock; start the process with NPROC={needed(len(cpu))}")
