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
A save that fails (a full disk, a read-only or vanished folder) raises `WriteFailed` with its step
removed, the earlier steps untouched; orbax's own reports of it (the ERROR logs of its writer
threads, the callbacks of writes still in flight into a closed event loop) are held back, since
the one line of WriteFailed says it all (OPAC2_JAX_DEBUG=1 lets them through).
A checkpoint written before the loop state held evaluation slots restores with idle slots
(`eval_lanes.strip`/`refill`); its meta then says `"eval_slots": false`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import pathlib
import shutil
import sys
import time
from typing import Any, Callable, Iterator

import jax
import numpy as np
import orbax.checkpoint as ocp

from envs_mjx.env import State
from opac2_jax.training import eval_lanes, run_files
from opac2_jax.training.loop import LoopState
from opac2_jax.training.write_failure import WriteFailed, debug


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


# Keys that later versions added to every env state's metrics: a checkpoint written before one
# existed restores into the state without it, and the key starts at zero (its value on a reset).
ADDED_METRICS = ("cost_exception",)


def _map_env_states(state: LoopState, fn: Callable[[int, State], State]) -> LoopState:
    """`state` with fn(k, s) for each env state s in it: the members' envs (one per task block), then
    the evaluation slots' lanes (one per block), k counting them in that order."""
    m, count = state.members, iter(range(1 << 30))
    each = lambda x, f: tuple(f(v) for v in x) if isinstance(x, tuple) else f(x)  # noqa: E731
    env = each(m.env, lambda s: fn(next(count), s))
    evals = None if m.evals is None else each(m.evals, lambda sl: sl.replace(env=fn(next(count), sl.env)))
    return state.replace(members=m.replace(env=env, evals=evals))


def _env_states(state: LoopState) -> list[State]:
    found: list[State] = []
    _map_env_states(state, lambda k, s: found.append(s) or s)
    return found


def _without_added_metrics(state: LoopState) -> LoopState:
    return _map_env_states(state, lambda k, s: s.replace(
        metrics={n: v for n, v in s.metrics.items() if n not in ADDED_METRICS}))


def _with_added_metrics(state: LoopState, full: LoopState) -> LoopState:
    """A state restored without ADDED_METRICS, completed with their values in `full` (a fresh init)."""
    fresh = _env_states(full)
    return _map_env_states(state, lambda k, s: s.replace(
        metrics={n: s.metrics.get(n, v) for n, v in fresh[k].metrics.items()}))


def _forms(template: LoopState) -> list[tuple[LoopState, Callable[[LoopState], LoopState], bool]]:
    """The forms a checkpoint of this run may have been written in, newest first: (the state in that
    form, how to complete a restored one, whether it held evaluation slots)."""
    lanes = template.eval_clock is not None
    forms = [(template, lambda s: s, True)]
    if lanes:  # written before the state held evaluation slots
        forms.append((eval_lanes.strip(template), lambda s: eval_lanes.refill(s, template), False))
    for form, complete, slots in list(forms):  # written before the env states held ADDED_METRICS
        forms.append((_without_added_metrics(form), lambda s, c=complete: c(_with_added_metrics(s, template)), slots))
    return forms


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


# Loggers orbax reports a failed save through, besides the exception itself.
_ORBAX_LOGGERS = ("absl", "asyncio")


class _Held(logging.Filter):
    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def filter(self, record: logging.LogRecord) -> bool:
        self.records.append(record)
        return False


def _orbax_unraisable(unraisable: Any) -> bool:
    """An unraisable exception of a failed save's writes still in flight: tensorstore calling back
    into the save's closed event loop, or an orbax coroutine collected at exit."""
    exc = unraisable.exc_value
    if isinstance(exc, RuntimeError) and "Event loop is closed" in str(exc):
        return True
    code = getattr(unraisable.object, "cr_code", None) or getattr(unraisable.object, "__code__", None)
    tb = unraisable.exc_traceback
    files = [code.co_filename] if code is not None else []
    while tb is not None:
        files.append(tb.tb_frame.f_code.co_filename)
        tb = tb.tb_next
    return any("orbax" in f for f in files)


def _hush_failed_save() -> None:
    """From a failed save on, for the rest of the process: drop what orbax still reports of it."""
    for name in _ORBAX_LOGGERS:
        logging.getLogger(name).addFilter(lambda record: False)
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        if not _orbax_unraisable(unraisable):
            previous(unraisable)

    sys.unraisablehook = hook


@contextlib.contextmanager
def _quiet_save() -> Iterator[None]:
    """Hold orbax's reports during a save (log records, unraisable exceptions of its writer
    threads): let them through after a save that succeeds, drop them (and what follows,
    `_hush_failed_save`) after one that fails. OPAC2_JAX_DEBUG=1: hold nothing."""
    if debug():
        yield
        return
    held = _Held()
    raised: list[Any] = []
    previous = sys.unraisablehook

    def hold(unraisable: Any) -> None:
        raised.append(unraisable) if _orbax_unraisable(unraisable) else previous(unraisable)

    for name in _ORBAX_LOGGERS:
        logging.getLogger(name).addFilter(held)
    sys.unraisablehook = hold
    saved = False
    try:
        yield
        saved = True
    finally:
        for name in _ORBAX_LOGGERS:
            logging.getLogger(name).removeFilter(held)
        sys.unraisablehook = previous
        if not saved:
            _hush_failed_save()
    for record in held.records:
        logging.getLogger(record.name).handle(record)
    for unraisable in raised:
        previous(unraisable)


class Checkpointer:
    """Save and restore LoopStates under RUN_DIR/checkpoints, keeping the last `keep`.

    `write_json` writes the checkpointer's own files (sizes.json); a run passes its folder's writer
    (`opac2_jax.run.folder.write_json`), so every file of the folder goes through the folder's owner."""

    def __init__(self, run_dir: pathlib.Path, keep: int, with_buffers: bool,
                 write_json: Callable[[pathlib.Path, Any], None] = run_files.write_json):
        self.directory = run_files.checkpoints_dir(run_dir).resolve()
        self._write_json = write_json
        self.with_buffers = with_buffers
        self._failed = False
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False),
        )

    def save(self, state: LoopState, meta: dict[str, Any]) -> None:
        """Write the whole state at its step (synchronously: the step is complete when this returns);
        WriteFailed, with the step's partial files removed, if it cannot be written."""
        step = int(state.step)
        core, buffers = _split(state)
        meta = {**meta, "buffers": self.with_buffers, "signature": _signature(core),
                "buffer_signature": _signature(buffers)}
        items = {"state": ocp.args.StandardSave(_to_items(core)), "meta": ocp.args.JsonSave(meta)}
        if self.with_buffers:
            items["buffers"] = ocp.args.StandardSave(_to_items(buffers))
        try:
            with _quiet_save():
                self.manager.save(step, args=ocp.args.Composite(**items), force=True)
                self.manager.wait_until_finished()
                if jax.process_count() == 1:  # other processes' files may not be visible from this one
                    step_dir = self._step_dir(step)
                    self._write_json(step_dir / SIZES, _file_sizes(step_dir))
        except Exception as exc:  # orbax reports an OS error as a ValueError (tensorstore's), among others
            self._failed = True
            self._remove_step(step)
            raise WriteFailed("the checkpoint", self._step_dir(step), exc, step) from exc

    def _remove_step(self, step: int) -> None:
        """Remove what a failed save of `step` left (its temporary directory, or the step itself if
        only sizes.json failed); again after a moment, for writes still in flight when it failed."""
        for attempt in range(3):
            if attempt:
                time.sleep(0.5)
            left = [p for p in self.directory.glob(f"{step}*") if p.name == str(step)
                    or p.name.startswith(f"{step}.orbax-checkpoint-tmp")] if self.directory.is_dir() else []
            for path in left:
                shutil.rmtree(path, ignore_errors=True)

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
        matching = [f for f in _forms(template) if meta.get("signature") == _signature(_split(f[0])[0])]
        if not matching:
            raise CheckpointError(f"checkpoint {step} in {self.directory} belongs to a different configuration "
                                  "(array shapes differ)")
        template, complete, slots = matching[0]
        core_t, buffers_t = _split(template)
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
        return (complete(state), meta) if slots else (complete(state), {**meta, "eval_slots": False})

    def close(self) -> None:
        try:
            self.manager.close()
        except Exception:
            if not self._failed:
                raise  # after a failed save, the failure is what the run reports


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
