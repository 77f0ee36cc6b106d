"""Run under XLA_FLAGS=--xla_force_host_platform_device_count=2 by test_sharding.py: OPAC² on PointGoal2
with its members on two devices, once straight through and once interrupted then resumed (a fresh
process, so the pool is sized first). No evaluation, whose MJX compile would double the cost (the toy-env
sharded runs cover the sharded evaluation)."""

import sys

from opac2_jax.training import cpu_pool

cpu_pool.ensure()  # before anything starts the CPU backend, as train.py does
import jax  # noqa: E402

from tests.train._util import MJX, run_train  # noqa: E402

out = sys.argv[1]
args = [*MJX, "--eval-every", "0", "--checkpoint-every", "100", "--devices", "2"]
assert len(jax.devices()) == 2, jax.devices()
assert run_train(*args, "--total-steps", "200", "--out", f"{out}/two") == 0
assert run_train(*args, "--total-steps", "100", "--out", f"{out}/part") == 0
assert run_train("--resume", f"{out}/part", "--total-steps", "200", "--no-progress") == 0
