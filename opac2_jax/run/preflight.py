"""Which folders a run writes and whether it may, and their locks: all of it before JAX is imported.

`claim_folders(cfg)`, for flags `checks.command_line` has checked, chooses the program folder
(`program_dir`) and the tasks' (`task_dirs`), locks them for this process (`opac2_jax.run.lock`)
and refuses, in one line (ConfigError, exit 2) and within a second, a fresh run's folder that holds
files (without --overwrite), a resume without a complete checkpoint (`check_folder`), and a folder
that another live run writes. `claim(cli)` makes the flags' checks first. Needs neither JAX nor MuJoCo.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
import time
from typing import Optional

from opac2_jax.run import checks, lock
from opac2_jax.run import folder as rundir
from opac2_jax.run.flags import ConfigError, TrainConfig
from opac2_jax.training.distributed import process_index_from_env


def program_dir(cfg: TrainConfig) -> pathlib.Path:
    """The program's folder: --out, else runs/<env or env+env...>__<algo>__<time>."""
    if cfg.out is not None:
        return cfg.out
    names = cfg.task_names()
    env = names[0] if len(names) == 1 else "+".join(names)
    return pathlib.Path("runs") / f"{env}__{cfg.algo}__{time.strftime('%Y%m%d-%H%M%S')}"


def task_dirs(cfg: TrainConfig, program: pathlib.Path) -> tuple[pathlib.Path, ...]:
    """Each task's run folder: the program's own for one task, a subfolder per task for several."""
    names = cfg.task_names()
    return (program,) if len(names) == 1 else tuple(program / name for name in names)


def check_folder(run_dir: pathlib.Path, resume: bool, overwrite: bool) -> None:
    """Refuse to clobber a run: a fresh run needs an empty (or absent) folder, the writers' lock
    files aside, or --overwrite of a run folder; a resume needs a complete checkpoint."""
    if resume:
        if rundir.last_checkpoint(run_dir) is None:
            raise ConfigError(f"--resume {run_dir}: no complete checkpoint in {rundir.checkpoints_dir(run_dir)}")
        return
    if rundir.contents(run_dir):
        if not overwrite:
            raise ConfigError(f"--out {run_dir} already holds files; pass --resume {run_dir} or --overwrite")
        if not (rundir.is_run_dir(run_dir) or rundir.is_program_dir(run_dir)):
            raise ConfigError(f"--overwrite refuses {run_dir}: it is not a run directory (no config.json)")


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
    """`claim_folders` of the flags a command line runs (`checks.command_line`)."""
    return claim_folders(checks.command_line(cli))


def claim_folders(cfg: TrainConfig) -> Claim:
    """The checked flags' folders, locked for this process where the environment names its index
    (else at `Claim.confirm`); ConfigError otherwise, with nothing created or changed."""
    resume = cfg.resume is not None
    run_dir = program_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--out {run_dir} is not writable: it is a file")
    folders = tuple(dict.fromkeys([run_dir, *task_dirs(cfg, run_dir)]))
    claimed = Claim(run_dir, folders, None if resume else _first_missing(run_dir))
    process = process_index_from_env(cfg.distributed)
    try:
        if process is not None:
            claimed.held.append(_lock(run_dir, process))
        # checked under the program folder's lock, before the task folders (created by their locks)
        check_folder(run_dir, resume, cfg.overwrite)
        for folder in folders[1:] if process is not None else ():
            claimed.held.append(_lock(folder, process))
    except ConfigError:
        claimed.refused()
        raise
    return claimed
