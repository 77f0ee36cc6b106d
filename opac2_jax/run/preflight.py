"""What train.py refuses from the flags and the run folders alone, and the folders' locks: all of it
before JAX is imported.

`claim(cli)` checks the flags as far as no registry is needed (domains, plain contradictions; for
--resume the saved run's), chooses the program folder, locks it and every task's run folder for
this process (`opac2_jax.run.lock`) and refuses, in one line (ConfigError, exit 2) and within a
second, a fresh run's folder that holds files (without --overwrite), a resume without a complete
checkpoint, and a folder that another live run writes. Needs neither JAX nor MuJoCo.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
from typing import Optional

from opac2_jax.run import lock
from opac2_jax.run import plan as plan_lib
from opac2_jax.run.flags import ConfigError, TrainConfig
from opac2_jax.training.distributed import process_index_from_env


def _first_missing(path: pathlib.Path) -> Optional[pathlib.Path]:
    """The outermost directory of `path` that does not exist yet (what creating it would add)."""
    missing = None
    for p in [path, *path.parents]:
        if p.exists():
            break
        missing = p
    return missing


def _lock(run_dir: pathlib.Path, process: int) -> lock.Lock:
    try:
        return lock.claim(run_dir, process)
    except lock.Busy as exc:
        raise ConfigError(str(exc)) from None
    except OSError as exc:
        raise ConfigError(f"{run_dir} is not writable: {exc.strerror or exc}") from None


@dataclasses.dataclass
class Claim:
    """The folders this process writes (the program folder first, then each task's where they
    differ) with their locks, none until the process index is known (`confirm`)."""

    run_dir: pathlib.Path  # the program folder (a single task's own run folder)
    folders: tuple[pathlib.Path, ...]
    created: Optional[pathlib.Path]  # the outermost directory this run created, if any
    held: list[lock.Lock] = dataclasses.field(default_factory=list)

    def confirm(self, process: int) -> None:
        """Hold the locks of jax.distributed process `process` (taken before JAX where the
        environment named the index, now otherwise), the program folder's first."""
        if self.held and self.held[0].process == process:
            return
        self.release()
        for folder in self.folders:
            self.held.append(_lock(folder, process))

    def holds(self, filename: Optional[str]) -> bool:
        """Is `filename` (an OSError's) inside these folders? No name: has the program folder gone?"""
        if not filename:
            return not self.run_dir.is_dir()
        path = pathlib.Path(filename).absolute()
        return any(path == f.absolute() or f.absolute() in path.parents for f in self.folders)

    def refused(self) -> None:
        """The run is refused before training: release, then remove the directories it created, as
        far as nothing else has come into them meanwhile."""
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
        while self.held:
            self.held.pop().release()


def claim(cli: TrainConfig) -> Claim:
    """The checked flags' folders, locked for this process where the environment names its index
    (else at `Claim.confirm`); ConfigError otherwise, with nothing created or changed."""
    if cli.resume is not None and cli.resume.is_dir():
        busy = lock.holder(cli.resume)  # said first: a live run's folder may lack its config.json yet
        if busy is not None:
            raise ConfigError(str(lock.Busy(cli.resume / lock.lock_name(busy.process), busy)))
    cfg = plan_lib.plain_flags(cli)
    resume = cfg.resume is not None
    run_dir = plan_lib.program_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--out {run_dir} is not writable: it is a file")
    folders = tuple(dict.fromkeys([run_dir, *plan_lib.task_dirs(cfg, run_dir)]))
    claimed = Claim(run_dir, folders, None if resume else _first_missing(run_dir))
    process = process_index_from_env(cfg.distributed)
    try:
        if process is not None:
            claimed.held.append(_lock(run_dir, process))
        # checked under the program folder's lock, before the task folders (created by their locks)
        plan_lib.check_folder(run_dir, resume, cfg.overwrite)
        for folder in folders[1:] if process is not None else ():
            claimed.held.append(_lock(folder, process))
    except ConfigError:
        claimed.refused()
        raise
    return claimed
