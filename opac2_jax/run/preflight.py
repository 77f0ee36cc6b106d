"""What train.py refuses from the run folder alone, and the folder's lock: before JAX is imported.

`claim_folder(cfg)` chooses the run directory, locks it for this process (`opac2_jax.run.lock`)
and refuses, in one line (ConfigError, exit 2) and within a second, a folder that holds files
(fresh runs without --overwrite), holds no complete checkpoint (--resume), or that another live
run writes. Needs neither JAX nor MuJoCo.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
import time
from typing import Optional

from opac2_jax.run import folder as rundir
from opac2_jax.run import lock
from opac2_jax.run.flags import ConfigError, TrainConfig
from opac2_jax.training.distributed import process_index_from_env


def default_run_dir(cfg: TrainConfig) -> pathlib.Path:
    """--out, else runs/<env>__<algo>__<time>."""
    return cfg.out or pathlib.Path("runs") / f"{cfg.env}__{cfg.algo}__{time.strftime('%Y%m%d-%H%M%S')}"


def check_fresh(run_dir: pathlib.Path, overwrite: bool) -> None:
    """A fresh run starts in an empty or missing folder (lock files aside), or with --overwrite in
    a run directory."""
    if rundir.contents(run_dir):
        if not overwrite:
            raise ConfigError(f"--out {run_dir} already holds files; pass --resume {run_dir} or --overwrite")
        if not rundir.is_run_dir(run_dir):
            raise ConfigError(f"--overwrite refuses {run_dir}: it is not a run directory (no config.json)")


def _first_missing(path: pathlib.Path) -> Optional[pathlib.Path]:
    """The outermost directory of `path` that does not exist yet (what creating it would add)."""
    missing = None
    for p in [path, *path.parents]:
        if p.exists():
            break
        missing = p
    return missing


@dataclasses.dataclass
class RunFolder:
    """The run directory this process writes, with its lock (None until the process index is
    known, where only jax.distributed can tell it)."""

    run_dir: pathlib.Path
    created: Optional[pathlib.Path]  # the outermost directory this run created, if any
    held: Optional[lock.Lock]

    def confirm(self, process: int) -> None:
        """Hold the lock of jax.distributed process `process` (claimed before JAX where the
        environment named the index; claimed now otherwise)."""
        if self.held is not None and self.held.process == process:
            return
        if self.held is not None:
            self.held.release()
            self.held = None
        self.held = _claim(self.run_dir, process)

    def refused(self) -> None:
        """The run is refused before training: remove the directories it created, as far as
        nothing else has come into them meanwhile."""
        self.release()
        if self.created is None:
            return
        shutil.rmtree(self.run_dir, ignore_errors=True)
        for parent in self.run_dir.parents:
            if parent != self.created and self.created not in parent.parents:
                break
            try:
                parent.rmdir()
            except OSError:
                break  # not empty (another run's), or gone

    def release(self) -> None:
        if self.held is not None:
            self.held.release()
            self.held = None


def _claim(run_dir: pathlib.Path, process: int) -> lock.Lock:
    try:
        return lock.claim(run_dir, process)
    except lock.Busy as exc:
        raise ConfigError(str(exc)) from None
    except OSError as exc:
        raise ConfigError(f"--out {run_dir} is not writable: {exc.strerror or exc}") from None


def claim_folder(cfg: TrainConfig) -> RunFolder:
    """The run directory of `cfg`, locked for this process and checked; ConfigError otherwise,
    with nothing created or changed."""
    process = process_index_from_env(cfg.distributed)
    if cfg.resume is not None:
        run_dir = cfg.resume
        try:
            rundir.read_config(run_dir)
        except rundir.RunDirError as exc:
            raise ConfigError(f"--resume: {exc}") from None
        folder = RunFolder(run_dir, None, None if process is None else _claim(run_dir, process))
        if rundir.last_checkpoint(run_dir) is None:
            folder.release()
            raise ConfigError(f"--resume {run_dir}: no complete checkpoint in {rundir.checkpoints_dir(run_dir)}")
        return folder
    run_dir = default_run_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--out {run_dir} is not writable: it is a file")
    folder = RunFolder(run_dir, _first_missing(run_dir), None)
    try:
        if process is not None:  # else locked once jax.distributed names this process
            folder.held = _claim(run_dir, process)
        check_fresh(run_dir, cfg.overwrite)
    except ConfigError:
        folder.refused()
        raise
    return folder
