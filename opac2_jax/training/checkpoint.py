"""Whole-run checkpoints with orbax: train states, targets, α, RNG keys, env states, counters, buffers.

Orbax writes each step into a temporary directory and renames it when complete, so a crash while
writing never leaves a checkpoint that looks valid. The state is stored as its flat list of leaves
(MJX data holds zero-size arrays, which orbax cannot write; they are rebuilt from the template),
with a signature of every leaf's shape and dtype so that a checkpoint of another run is refused.
Sharded states are written shard by shard (under jax.distributed each process writes its own
members' shards) and restored into the template's sharding; a state the template leaves uncommitted
(a single-device run) is restored uncommitted too, so the resumed run loads the fresh run's compiled
programs from the compilation cache instead of compiling them again.
Buffers are a separate item so they can be left out (`--no-buffer-checkpoint`), at the price of
an inexact resume. A single-process save also lists every file's size (`sizes.json`), so a step cut
short later (a full disk, a partial copy) is refused before orbax reads it.
A checkpoint written before the loop state held evaluation slots restores with idle slots
(`eval_lanes.strip`/`refill`); its meta then says `"eval_slots": false`.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from opac2_jax.run import folder as rundir
from opac2_jax.training import eval_lanes
from opac2_jax.training.loop import LoopState


SIZES = "sizes.json"


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or does not match the run."""


def _file_sizes(step_dir: pathlib.Path) -> dict[str, int]:
    """The items' files (orbax may rewrite the step's own top-level metadata later)."""
    return {str(f.relative_to(step_dir)): f.stat().st_size
            for f in sorted(step_dir.glob("*/**/*")) if f.is_file()}


def _check_sizes(step_dir: pathlib.Path) -> None:
    """Refuse a step whose files differ from those its save listed (orbax, reading a short file,
    fails in one read while its other reads still call back into a closed event loop)."""
    listed = step_dir / SIZES
    if not listed.is_file():
        return  # written by another process layout or an older version: orbax checks what it can
    try:
        expected = json.loads(listed.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{listed} is unreadable ({exc})") from exc
    found = _file_sizes(step_dir)
    for name, size in sorted(expected.items()):
        if found.get(name) != size:
            have = "is missing" if name not in found else f"holds {found[name]:,} of {size:,} bytes"
            raise CheckpointError(f"checkpoint {step_dir.name} in {step_dir.parent} is incomplete: {name} {have}")


def _split(state: LoopState) -> tuple[LoopState, dict]:
    members = state.members
    core = state.replace(members=members.replace(buffer=None, val_buffer=None))
    return core, {"buffer": members.buffer, "val_buffer": members.val_buffer}


def _signature(tree: Any) -> str:
    leaves = jax.tree.leaves(tree)
    text = ";".join(f"{tuple(np.shape(x))}:{np.dtype(x.dtype).name}" for x in leaves)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _to_items(tree: Any) -> dict[str, Any]:
    return {f"{i:05d}": x for i, x in enumerate(jax.tree.leaves(tree)) if np.size(x) > 0}


def _from_items(template: Any, items: dict[str, Any]) -> Any:
    leaves, treedef = jax.tree.flatten(template)
    out = [_placed(items.get(f"{i:05d}", x)) if np.size(x) > 0 else x for i, x in enumerate(leaves)]
    return jax.tree.unflatten(treedef, out)


def _placed(x: Any) -> Any:
    """A leaf read into host memory goes to the default device uncommitted, as a fresh init's outputs are."""
    return jax.device_put(x) if isinstance(x, np.ndarray) else x


def _committed(x: Any) -> bool:
    return isinstance(x, jax.Array) and x.committed


def _abstract(items: dict[str, Any]) -> dict[str, Any]:
    """Restore targets with the template's placement: a committed leaf into its sharding (each process
    reads only its own shards), an uncommitted one into host memory (placed by `_placed`).

    A committed copy of an uncommitted leaf would change the programs' input shardings, hence
    their compilation-cache keys."""
    return {k: jax.ShapeDtypeStruct(np.shape(v), v.dtype, sharding=v.sharding) if _committed(v)
            else np.empty(np.shape(v), v.dtype) for k, v in items.items()}


class Checkpointer:
    """Save and restore LoopStates under RUN_DIR/checkpoints, keeping the last `keep`."""

    def __init__(self, run_dir: pathlib.Path, keep: int, with_buffers: bool):
        self.directory = rundir.checkpoints_dir(run_dir).resolve()
        self.with_buffers = with_buffers
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False),
        )

    def save(self, state: LoopState, meta: dict[str, Any]) -> None:
        """Write the whole state at its step (synchronously: the step is complete when this returns)."""
        core, buffers = _split(state)
        meta = {**meta, "buffers": self.with_buffers, "signature": _signature(core),
                "buffer_signature": _signature(buffers)}
        items = {"state": ocp.args.StandardSave(_to_items(core)), "meta": ocp.args.JsonSave(meta)}
        if self.with_buffers:
            items["buffers"] = ocp.args.StandardSave(_to_items(buffers))
        self.manager.save(int(state.step), args=ocp.args.Composite(**items), force=True)
        self.manager.wait_until_finished()
        if jax.process_count() == 1:  # other processes' files may not be visible from this one
            step_dir = self._step_dir(int(state.step))
            rundir.write_json(step_dir / SIZES, _file_sizes(step_dir))

    def _step_dir(self, step: int) -> pathlib.Path:
        return self.directory / str(step)  # orbax's default step name

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def restore(self, template: LoopState, step: int | None = None) -> tuple[LoopState, dict]:
        """Restore into the structure of `template` (a freshly initialised state of the same run)."""
        step = self.manager.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no checkpoint found in {self.directory}")
        _check_sizes(self._step_dir(step))
        try:
            meta = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as exc:  # orbax raises many types for corrupt data
            raise CheckpointError(f"checkpoint {step} in {self.directory} is unreadable: {_first_line(exc)}") from exc
        full = template
        legacy = template.eval_clock is not None and meta.get("signature") == _signature(
            _split(eval_lanes.strip(template))[0])
        if legacy:  # written before the state held evaluation slots
            template = eval_lanes.strip(template)
        core_t, buffers_t = _split(template)
        if meta.get("signature") != _signature(core_t):
            raise CheckpointError(f"checkpoint {step} in {self.directory} belongs to a different configuration "
                                  "(array shapes differ)")
        try:
            items = {"state": ocp.args.StandardRestore(_abstract(_to_items(core_t)))}
            if meta.get("buffers"):
                items["buffers"] = ocp.args.StandardRestore(_abstract(_to_items(buffers_t)))
            restored = self.manager.restore(step, args=ocp.args.Composite(**items))
        except Exception as exc:
            raise CheckpointError(f"checkpoint {step} in {self.directory} cannot be restored: {_first_line(exc)}") from exc
        core = _from_items(core_t, restored["state"])
        buffers = _from_items(buffers_t, restored["buffers"]) if meta.get("buffers") else buffers_t
        members = core.members.replace(buffer=buffers["buffer"], val_buffer=buffers["val_buffer"])
        state = core.replace(members=members)
        return (eval_lanes.refill(state, full), {**meta, "eval_slots": False}) if legacy else (state, meta)

    def close(self) -> None:
        self.manager.close()


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
