"""The part of the run-folder format that the training layer writes itself: where a run's
checkpoints lie and which of them are complete, and how a whole file is replaced atomically (the
checkpointer's sizes.json so, and every whole file of `opac2_jax.run.folder`, which re-exports
these names). It sits below the run layer so the checkpointer needs nothing above it. No JAX.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
from typing import Any, Optional

CHECKPOINTS = "checkpoints"


def checkpoints_dir(run_dir: pathlib.Path) -> pathlib.Path:
    """The orbax checkpoint directory of a run."""
    return run_dir / CHECKPOINTS


def complete_checkpoints(run_dir: pathlib.Path) -> list[pathlib.Path]:
    """The finished checkpoint steps of a run, oldest first (orbax renames a step's temporary
    directory to the bare step number only when it is complete)."""
    directory = checkpoints_dir(run_dir)
    if not directory.is_dir():
        return []
    return sorted((p for p in directory.iterdir() if p.name.isdigit() and p.is_dir()), key=lambda p: int(p.name))


def last_checkpoint(run_dir: pathlib.Path) -> Optional[pathlib.Path]:
    """The newest complete checkpoint step of a run, None where there is none."""
    steps = complete_checkpoints(run_dir)
    return steps[-1] if steps else None


def atomic_write(path: pathlib.Path, text: str) -> None:
    """Replace `path` by `text` in one rename, so no reader or crash sees a partial file."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):  # a read-only or vanished folder holds no tmp to remove
            tmp.unlink(missing_ok=True)
        raise


def write_json(path: pathlib.Path, obj: Any) -> None:
    """An indented JSON file, replaced atomically; values JSON cannot hold are written as text."""
    atomic_write(path, json.dumps(obj, indent=2, default=str) + "\n")

