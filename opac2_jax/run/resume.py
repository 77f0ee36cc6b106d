"""What `--resume RUN_DIR` runs: the saved run's flags, with only the settings that may change
taken from the command line. Reads the folder's config.json or program.json; no JAX."""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Optional

from opac2_jax.run import folder as rundir
from opac2_jax.run import lock
from opac2_jax.run.flags import ConfigError, TrainConfig, config_from_json

# Settings that may differ between a run and its resume.
RESUMABLE = {"resume", "progress", "tensorboard", "total_steps", "out", "overwrite", "drop_diverged", "devices",
             "distributed", "first_chunk_timeout", "compile_cache"}


def refuse_busy(run_dir: pathlib.Path, process: Optional[int] = 0) -> None:
    """ConfigError where another live run writes `run_dir`: said before its files are read, since a
    live run's folder may lack its config.json yet.

    Only the lock of this process's own index counts (`process`, from the launcher's variables):
    under jax.distributed the peers of the same launch take theirs at the same moment, so another
    index's lock may be a peer's, not a second run's. None (the index is known only once JAX has
    joined) leaves the refusal to the claim of the folder."""
    busy = lock.holder(run_dir, process) if process is not None and run_dir.is_dir() else None
    if busy is not None:
        raise ConfigError(str(lock.Busy(run_dir / lock.lock_name(busy.process), busy)))


def saved_flags(run_dir: pathlib.Path) -> TrainConfig:
    """The flags a run folder was trained with (a packed run's program folder, or a run's own)."""
    try:
        record = rundir.read_program(run_dir) if rundir.is_program_dir(run_dir) else rundir.read_config(run_dir)
        return config_from_json(record["train_config"])
    except rundir.RunDirError as exc:
        raise ConfigError(f"--resume: {exc}")
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"--resume {run_dir}: config.json is unreadable ({type(exc).__name__})")


def merge(cli: TrainConfig) -> TrainConfig:
    """The saved flags of --resume's folder, with only the settings that may change taken from the
    command line; ConfigError for any other flag that contradicts the saved run."""
    run_dir = cli.resume
    saved = saved_flags(run_dir)
    default = TrainConfig()
    for f in {f.name for f in dataclasses.fields(TrainConfig)} - RESUMABLE:
        given, kept = getattr(cli, f), getattr(saved, f)
        if given != getattr(default, f) and given != kept:
            raise ConfigError(f"--{f.replace('_', '-')}={given} conflicts with the saved run's value {kept}")

    def chosen(name: str):  # the saved topology and length unless the command line names others
        given = getattr(cli, name)
        return given if given != getattr(default, name) else getattr(saved, name)

    return dataclasses.replace(saved, resume=run_dir, out=run_dir, overwrite=False, progress=cli.progress,
                               tensorboard=cli.tensorboard, drop_diverged=cli.drop_diverged,
                               first_chunk_timeout=cli.first_chunk_timeout, compile_cache=cli.compile_cache,
                               devices=chosen("devices"), distributed=chosen("distributed"),
                               total_steps=chosen("total_steps"))
