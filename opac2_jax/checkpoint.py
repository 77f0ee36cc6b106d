"""Whole-run checkpoints with orbax: train states, targets, α, RNG keys, env states, counters, buffers.

Orbax writes each step into a temporary directory and renames it when complete, so a crash while
writing never leaves a checkpoint that looks valid. Buffers are a separate item so they can be left
out (`--no-buffer-checkpoint`), at the price of an inexact resume.
"""

from __future__ import annotations

import pathlib
from typing import Any

import jax
import orbax.checkpoint as ocp

from opac2_jax.loop import LoopState


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or does not match the run."""


def _split(state: LoopState) -> tuple[LoopState, dict]:
    members = state.members
    core = state.replace(members=members.replace(buffer=None, val_buffer=None))
    return core, {"buffer": members.buffer, "val_buffer": members.val_buffer}


class Checkpointer:
    """Save and restore LoopStates under RUN_DIR/checkpoints, keeping the last `keep`."""

    def __init__(self, run_dir: pathlib.Path, keep: int, with_buffers: bool):
        self.directory = (run_dir / "checkpoints").resolve()
        self.with_buffers = with_buffers
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False),
        )

    def save(self, state: LoopState, meta: dict[str, Any]) -> None:
        core, buffers = _split(state)
        step = int(state.step)
        items = {"state": ocp.args.StandardSave(core), "meta": ocp.args.JsonSave({**meta, "buffers": self.with_buffers})}
        if self.with_buffers:
            items["buffers"] = ocp.args.StandardSave(buffers)
        self.manager.save(step, args=ocp.args.Composite(**items), force=True)
        self.manager.wait_until_finished()

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def restore(self, template: LoopState, step: int | None = None) -> tuple[LoopState, dict]:
        """Restore into the structure of `template` (a freshly initialised state of the same run)."""
        step = self.manager.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no checkpoint found in {self.directory}")
        core_t, buffers_t = _split(template)
        abstract = lambda t: jax.tree.map(ocp.utils.to_shape_dtype_struct, t)
        try:
            meta = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
            items = {"state": ocp.args.StandardRestore(abstract(core_t))}
            if meta.get("buffers"):
                items["buffers"] = ocp.args.StandardRestore(abstract(buffers_t))
            restored = self.manager.restore(step, args=ocp.args.Composite(**items))
        except Exception as exc:  # orbax raises many types for corrupt or mismatched data
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise CheckpointError(f"checkpoint {step} in {self.directory} cannot be restored: {msg}") from exc
        core = restored["state"]
        buffers = restored["buffers"] if meta.get("buffers") else buffers_t
        members = core.members.replace(buffer=buffers["buffer"], val_buffer=buffers["val_buffer"])
        return core.replace(members=members), meta

    def close(self) -> None:
        self.manager.close()
