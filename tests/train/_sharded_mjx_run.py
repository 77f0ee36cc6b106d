"""Run under XLA_FLAGS=--xla_force_host_platform_device_count=2 by test_sharding.py: SAC on PointGoal2,
one device vs two, and two devices interrupted then resumed (a fresh process, so the pool is sized first)."""

import sys

from opac2_jax import cpu_pool

cpu_pool.ensure()  # before anything starts the CPU backend, as train.py does
import jax  # noqa: E402

from tests.train._util import SHARDED_MJX, run_train  # noqa: E402

out = sys.argv[1]
assert len(jax.devices()) == 2, jax.devices()
assert run_train(*SHARDED_MJX, "--total-steps", "200", "--devices", "1", "--out", f"{out}/one") == 0
assert run_train(*SHARDED_MJX, "--total-steps", "200", "--devices", "2", "--out", f"{out}/two") == 0
assert run_train(*SHARDED_MJX, "--total-steps", "100", "--devices", "2", "--out", f"{out}/part") == 0
assert run_train("--resume", f"{out}/part", "--total-steps", "200", "--no-progress") == 0
