"""XLA:CPU's pool is sized with threads to spare per forced host device, and a mesh on a pool too small is refused."""

from __future__ import annotations

import types

import pytest

from opac2_jax.training import cpu_pool
from opac2_jax.run.flags import ConfigError


def test_ensure_sizes_the_pool_before_the_backend_starts(monkeypatch):
    monkeypatch.setattr(cpu_pool, "_backend_started", lambda: False)
    monkeypatch.setattr(cpu_pool, "_cores", lambda: 2)
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3")
    monkeypatch.delenv("NPROC", raising=False)
    cpu_pool.ensure()
    assert cpu_pool.pool_size() == 2 + 2 * 3
    monkeypatch.setenv("NPROC", "5")  # the user's choice stands
    cpu_pool.ensure()
    assert cpu_pool.pool_size() == 5


def test_a_pool_without_spare_threads_is_refused(monkeypatch):
    monkeypatch.setenv("NPROC", "2")
    cpus = [types.SimpleNamespace(platform="cpu")] * 2
    with pytest.raises(ConfigError, match="NPROC="):
        cpu_pool.check(cpus)
    cpu_pool.check([types.SimpleNamespace(platform="gpu")] * 2)  # other platforms have no such pool
    monkeypatch.setenv("NPROC", "3")
    cpu_pool.check(cpus)
