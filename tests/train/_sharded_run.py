"""Run under XLA_FLAGS=--xla_force_host_platform_device_count=4 by test_sharding.py (a fresh process)."""

import json
import pathlib
import sys

from opac2_jax.training import cpu_pool

cpu_pool.ensure()  # before anything starts the CPU backend, as train.py does
import jax  # noqa: E402

from opac2_jax.training.sharding import init_state, make_mesh  # noqa: E402
from tests.train._util import TOY, run_train  # noqa: E402

out = sys.argv[1]
assert len(jax.devices()) == 4, jax.devices()
args = ["--algo", "sac", *TOY, "--num-seeds", "4", "--update-after", "400", "--checkpoint-every", "250"]
assert run_train(*args, "--total-steps", "500", "--devices", "1", "--out", f"{out}/one") == 0
assert run_train(*args, "--total-steps", "500", "--devices", "4", "--out", f"{out}/four") == 0
assert run_train(*args, "--total-steps", "250", "--devices", "4", "--out", f"{out}/part") == 0
assert run_train("--resume", f"{out}/part", "--total-steps", "500", "--no-progress") == 0
assert run_train(*args, "--total-steps", "250", "--devices", "3", "--out", f"{out}/bad") == 2

# Where the arrays live: every member leaf split along the mesh, one member per device.
from opac2_jax.run import build, plan

run = plan.from_run_dir(pathlib.Path(out) / "four")
trainer = build.trainer(run, build.task_envs(run), num_envs=5, utd=1, batch_size=64, buffer_size=5000,
                        val_buffer_size=500, val_every=20, initial_steps=0, update_after=0, chunk_iterations=2)
mesh = make_mesh("4", 4)
inputs = build.init_inputs([m.seed for m in run.members], build.member_hparams(trainer.algo, run.members))
state = init_state(trainer, *inputs, mesh)  # as train.py builds it
state, _ = trainer.chunk(state)
placed = []
for leaf in jax.tree.leaves(state.members):
    if leaf.ndim == 0 or leaf.size == 0:
        continue
    shards = leaf.addressable_shards
    placed.append(sorted((s.device.id, s.index[0].start) for s in shards))
    assert len(shards) == 4 and all(s.data.shape[0] == 1 for s in shards), leaf.shape
print(json.dumps({"leaves": len(placed), "placement": placed[0]}))
