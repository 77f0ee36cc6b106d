"""The run directory's one owner: train.py writes it through here; analysis, plot, render and the
sweeps read it through here (docs/CONTRACTS.md §3).

    RUN_DIR/config.json                         the resolved config (`config_record`)
    RUN_DIR/timing.json                         seconds compiling, training, evaluating (process 0;
                                                process i > 0 writes timing.process<i>.json)
    RUN_DIR/members/<k>/metrics.jsonl, .csv     training records, one per chunk
    RUN_DIR/members/<k>/eval.jsonl, .csv        evaluation and diagnostics records
    RUN_DIR/members/<k>/owner.json              {"process": i}: who writes member k
    RUN_DIR/checkpoints/                        orbax (opac2_jax.training.checkpoint)
    RUN_DIR/writer.lock                         the writing process's lock and owner record
                                                (opac2_jax.run.lock); readers ignore it

Several tasks trained in one program (`train.py --env A,B`) share a program folder: each task's run
folder, laid out as above but for checkpoints, and beside them the program's own files:

    PROGRAM_DIR/program.json                    the program's flags and its tasks' folders
    PROGRAM_DIR/checkpoints/                    the one checkpoint of every task's members
    PROGRAM_DIR/<task>/config.json ...          a run folder per task ("program": "..")

Records are appended one line at a time and flushed, so a run killed mid-write leaves at most a
torn last line. The reading rule: text after the last newline is a torn write and is ignored;
every line before it must be a JSON object, else `RunDirError` (blank lines are skipped). Whole
files are replaced atomically (written beside the target, then renamed over it), so a reader
never sees half of one. A write that fails (a full disk, a read-only or vanished folder) raises
`WriteFailed` and leaves no part of itself: an append is cut back, a replacement's temporary file
removed. This module needs neither JAX nor MuJoCo.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import pathlib
import shutil
from typing import Any, Iterable, Mapping, Optional

from opac2_jax.run.lock import is_lock_file
# The checkpoints' part of the format, and the atomic writes, live below the run layer (the
# checkpointer uses them); they are this module's names too.
from opac2_jax.training.run_files import (CHECKPOINTS, atomic_write, checkpoints_dir, complete_checkpoints,
                                          last_checkpoint, write_json)  # noqa: F401  (their old home)
from opac2_jax.training.write_failure import WriteFailed

CONFIG = "config.json"
PROGRAM = "program.json"  # a program of several tasks: its flags and its tasks' folders
TIMING = "timing.json"
MEMBERS = "members"
OWNER = "owner.json"
TRAIN_RECORDS = "metrics"
EVAL_RECORDS = "eval"
# Keys config.json must hold for a reader to make sense of the members.
REQUIRED_KEYS = ("algo", "env", "members")


class RunDirError(ValueError):
    """A run directory that cannot be read; its message is the one line shown to the user."""


# ---------------------------------------------------------------------------------- paths
def member_dir(run_dir: pathlib.Path, member: int) -> pathlib.Path:
    """Where member `member`'s record files live."""
    return run_dir / MEMBERS / str(member)


def is_run_dir(path: pathlib.Path) -> bool:
    """True where a config.json says this directory holds a run."""
    return (path / CONFIG).is_file()


def is_program_dir(path: pathlib.Path) -> bool:
    """True where a program.json says this directory holds several tasks' runs trained in one program
    (each task's run folder inside it, the shared checkpoints beside them)."""
    return (path / PROGRAM).is_file()


def contents(run_dir: pathlib.Path) -> list[pathlib.Path]:
    """What a run directory holds besides the writers' lock files ([] where it does not exist)."""
    if not run_dir.is_dir():
        return []
    return [child for child in run_dir.iterdir() if not is_lock_file(child.name)]


def clear(directory: pathlib.Path) -> None:
    """Empty `directory` for --overwrite, keeping the writers' lock files (those of the folder and of
    a task folder inside it): the lock of the run that clears it stays held."""
    for child in contents(directory):
        if child.is_dir() and not child.is_symlink() and any(is_lock_file(c.name) for c in child.iterdir()):
            clear(child)
        elif child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


# ---------------------------------------------------------------------------------- writing
def package_versions() -> dict[str, str]:
    """Versions of the packages that decide a run's numbers, for config.json."""
    import importlib.metadata as md

    out = {}
    for p in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "warp-lang", "flax", "optax", "orbax-checkpoint"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            pass
    return out


def _resolved_fields(config: Any) -> dict[str, Any]:
    """A Config's fields with the value in use: `resolved_<name>` where the class derives a default."""
    return {f.name: getattr(config, f"resolved_{f.name}", getattr(config, f.name))
            for f in dataclasses.fields(config)}


def config_record(train_config: Mapping[str, Any], physics: Mapping[str, Any], algo_config: Any,
                  members: Iterable[Mapping[str, Any]], devices: int, processes: int, device: str,
                  matmul_precision: str, engine: str | None = None) -> dict[str, Any]:
    """The content of config.json: the run's settings as resolved, one entry per member.

    `train_config` is the TrainConfig as JSON (`config.config_to_json`), `algo_config` the
    algorithm's static Config (recorded with its resolved values), `members` the member dicts of
    `setup.build_algorithm`; `engine` the physics engine that steps the env (jax or warp; None for
    an env without one)."""
    tc = dict(train_config)
    return {
        "algo": tc["algo"], "env": tc["env"], "total_steps": tc["total_steps"], "num_envs": tc["num_envs"],
        "num_seeds": tc["num_seeds"], "variant": tc["variant"], "entropy": tc["entropy"],
        "num_q": tc["num_q"], "physics": dict(physics),
        "algo_config": {k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
                        for k, v in _resolved_fields(algo_config).items()},
        "members": [{k: v for k, v in m.items() if k != "overrides"} for m in members],
        "train_config": tc,
        "devices": devices, "processes": processes,
        "versions": package_versions(), "device": device, "matmul_precision": matmul_precision,
        "engine": engine,
    }


def _written(what: str, path: pathlib.Path, step: Optional[int], write: Any, *args: Any) -> None:
    """`write(*args)`, an OSError of it as WriteFailed."""
    try:
        write(*args)
    except OSError as exc:
        raise WriteFailed(what, path, exc, step) from exc


def write_config(run_dir: pathlib.Path, record: Mapping[str, Any], step: Optional[int] = None) -> None:
    _written(CONFIG, run_dir / CONFIG, step, write_json, run_dir / CONFIG, record)


def write_timing(run_dir: pathlib.Path, timing: Mapping[str, Any], process: int = 0) -> None:
    """timing.json for process 0, timing.process<i>.json for the others."""
    path = run_dir / (TIMING if process == 0 else f"timing.process{process}.json")
    _written(path.name, path, timing.get("steps"), write_json, path, timing)


# ---------------------------------------------------------------------------------- reading
def read_config(run_dir: pathlib.Path) -> dict[str, Any]:
    """config.json of a run, checked; RunDirError with a one-line reason otherwise."""
    if not run_dir.exists():
        raise RunDirError(f"{run_dir}: no such directory")
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir}: not a directory")
    path = run_dir / CONFIG
    if not path.is_file():
        raise RunDirError(f"{run_dir}: no {CONFIG}, so not a run directory")
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RunDirError(f"{path}: invalid JSON ({err.msg})") from None
    except UnicodeDecodeError:
        raise RunDirError(f"{path}: not a text file") from None
    if not isinstance(config, dict):
        raise RunDirError(f"{path}: expected a JSON object")
    missing = [key for key in REQUIRED_KEYS if key not in config]
    if missing:
        raise RunDirError(f"{path}: missing key(s) {', '.join(missing)}")
    if not isinstance(config["members"], list) or not config["members"]:
        raise RunDirError(f"{path}: 'members' must be a non-empty list")
    return config


def write_program(program_dir: pathlib.Path, record: Mapping[str, Any]) -> None:
    """program.json of a packed run: {"train_config": flags, "tasks": [{"env", "dir", "members"}]}."""
    _written(PROGRAM, program_dir / PROGRAM, None, write_json, program_dir / PROGRAM, record)


def read_program(program_dir: pathlib.Path) -> dict[str, Any]:
    """program.json of a packed run, checked; RunDirError with a one-line reason otherwise."""
    path = program_dir / PROGRAM
    try:
        record = json.loads(path.read_text())
    except OSError as err:
        raise RunDirError(f"{path}: cannot be read ({err.strerror or err})") from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise RunDirError(f"{path}: invalid JSON") from None
    if not isinstance(record, dict) or not isinstance(record.get("train_config"), dict) \
            or not isinstance(record.get("tasks"), list):
        raise RunDirError(f"{path}: expected train_config and tasks")
    return record


def read_timing(run_dir: pathlib.Path) -> dict[str, Any] | None:
    """timing.json of a run; None where it is missing or unreadable (a run that never got that far)."""
    try:
        timing = json.loads((run_dir / TIMING).read_text())
    except (OSError, ValueError):
        return None
    return timing if isinstance(timing, dict) else None


def read_jsonl(path: pathlib.Path) -> list[dict]:
    """The records of a JSONL file ([] if it does not exist), by the rule in the module docstring."""
    if not path.is_file():
        return []
    try:
        lines = path.read_text().split("\n")
    except UnicodeDecodeError:
        raise RunDirError(f"{path}: not a text file") from None
    lines.pop()  # "" after a final newline, else a torn write
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if not isinstance(record, dict):
            raise RunDirError(f"{path}: line {number} is not a JSON record (the file is corrupt)")
        records.append(record)
    return records


def read_csv(path: pathlib.Path) -> list[dict]:
    """The rows of a CSV record file with a header row; empty cells are missing values."""
    with path.open(newline="") as handle:
        return [dict(row) for row in csv.DictReader(handle)]


def read_records(member_dir: pathlib.Path, stem: str) -> list[dict]:
    """Records of `<stem>.jsonl` (preferred) or `<stem>.csv`; [] where neither exists."""
    jsonl, csv_path = member_dir / f"{stem}.jsonl", member_dir / f"{stem}.csv"
    if jsonl.is_file():
        return read_jsonl(jsonl)
    if csv_path.is_file():
        return read_csv(csv_path)
    return []


# ---------------------------------------------------------------------------------- record files
def _clean(value: Any) -> Any:
    v = float(value)
    return None if math.isnan(v) or math.isinf(v) else v


def _csv_text(columns: list[str], rows: Iterable[Mapping[str, Any]], header: bool) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if header:
        writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if row.get(c) is None else row.get(c) for c in columns])
    return buf.getvalue()


def _append(path: pathlib.Path, text: str) -> None:
    with path.open("a") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _size(path: pathlib.Path) -> Optional[int]:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return None


def _cut_back(path: pathlib.Path, size: Optional[int]) -> None:
    """Undo a failed append: the file as it was (cutting needs no space), or gone if it was new."""
    try:
        if size is None:
            path.unlink(missing_ok=True)
        else:
            os.truncate(path, size)
    except OSError:
        pass  # a read-only or vanished folder: nothing was appended either


class RecordFile:
    """A JSONL file and its CSV twin. The CSV columns are fixed by the first record written."""

    def __init__(self, directory: pathlib.Path, stem: str):
        self.jsonl = directory / f"{stem}.jsonl"
        self.csv = directory / f"{stem}.csv"
        self._columns: list[str] | None = None
        if self.csv.exists() and self.csv.stat().st_size > 0:
            with self.csv.open() as f:
                header = f.readline().strip()
            self._columns = header.split(",") if header else None

    def append(self, record: Mapping[str, Any]) -> None:
        """Write one record to both files and flush, so a crash loses at most this line; a write
        that fails takes the record out of both files again (WriteFailed)."""
        row = {k: _clean(v) if k != "step" else int(v) for k, v in record.items()}
        new_file = self._columns is None
        columns = list(row) if new_file else self._columns
        sizes = _size(self.jsonl), _size(self.csv)
        path = self.jsonl
        try:
            _append(self.jsonl, json.dumps(row) + "\n")
            path = self.csv
            _append(self.csv, _csv_text(columns, [row], header=new_file))
        except OSError as exc:
            _cut_back(self.jsonl, sizes[0])
            _cut_back(self.csv, sizes[1])
            raise WriteFailed(f"the {self.jsonl.stem} records", path, exc, row.get("step")) from exc
        self._columns = columns

    def trim(self, max_step: int) -> int:
        """Drop a torn last line and the records with step > max_step; returns the records kept."""
        kept = [r for r in read_jsonl(self.jsonl) if r.get("step", 0) <= max_step]
        _written(self.jsonl.name, self.jsonl, max_step, atomic_write, self.jsonl,
                 "".join(json.dumps(r) + "\n" for r in kept))
        if kept:
            self._columns = self._columns or list(kept[0])
            _written(self.csv.name, self.csv, max_step, atomic_write, self.csv, _csv_text(self._columns, kept, header=True))
        else:
            if self.csv.exists():
                self.csv.unlink()
            self._columns = None
        return len(kept)


class RunWriter:
    """Per-member record files under RUN_DIR/members/<k>/, plus optional TensorBoard.

    A process writes only the members it holds (`members`); owner.json says which process that
    was, so several hosts of one jax.distributed run never write the same file.
    """

    def __init__(self, run_dir: pathlib.Path, members: int | Iterable[int], tensorboard: bool = False,
                 process: int = 0):
        self.run_dir = run_dir
        self.members = list(range(members)) if isinstance(members, int) else list(members)
        self.train: list[RecordFile] = []
        self.eval: list[RecordFile] = []
        for k in self.members:
            d = member_dir(run_dir, k)
            _written(f"member {k}'s {OWNER}", d / OWNER, None, self._start_member, d, process)
            self.train.append(RecordFile(d, TRAIN_RECORDS))
            self.eval.append(RecordFile(d, EVAL_RECORDS))
        self._tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter  # optional dependency
            self._tb = [SummaryWriter(str(run_dir / "tensorboard" / str(k))) for k in self.members]

    @staticmethod
    def _start_member(directory: pathlib.Path, process: int) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        atomic_write(directory / OWNER, json.dumps({"process": process}) + "\n")

    def write(self, kind: str, step: int, per_member: Iterable[Mapping[str, Any]]) -> None:
        """One record per member held here, in the order of `members`."""
        files = self.train if kind == "train" else self.eval
        for k, rec in enumerate(per_member):
            files[k].append({"step": step, **rec})
            if self._tb is not None:
                for name, v in rec.items():
                    if name != "time" and v is not None and not math.isnan(float(v)):
                        self._tb[k].add_scalar(name, float(v), step)

    def trim(self, max_step: int) -> None:
        """Cut every record file back to a checkpoint's step (on resume)."""
        for f in self.train + self.eval:
            f.trim(max_step)

    def close(self) -> None:
        if self._tb is not None:
            for w in self._tb:
                w.close()


class ProgramWriter:
    """The record files of a program's members, each in its task's run folder: the members of task j
    are a block of the program's member axis, written under their task-local index."""

    def __init__(self, tasks: Iterable[tuple[pathlib.Path, Iterable[tuple[int, int]]]], owned: Iterable[int],
                 tensorboard: bool = False, process: int = 0):
        held = set(owned)
        self._writers: list[tuple[RunWriter, int]] = []  # (writer, how many of the owned rows it takes)
        for run_dir, members in tasks:
            local = [k for g, k in members if g in held]
            if local:
                self._writers.append((RunWriter(run_dir, local, tensorboard=tensorboard, process=process), len(local)))

    def write(self, kind: str, step: int, per_member: Iterable[Mapping[str, Any]]) -> None:
        """One record per owned member, in program order."""
        rows = list(per_member)
        for writer, n in self._writers:
            writer.write(kind, step, rows[:n])
            rows = rows[n:]

    def trim(self, max_step: int) -> None:
        for writer, _ in self._writers:
            writer.trim(max_step)

    def trim_eval(self, max_step: int) -> None:
        """Cut the evaluation records alone (a stopped run's final evaluation, off the schedule)."""
        for writer, _ in self._writers:
            for f in writer.eval:
                f.trim(max_step)

    def close(self) -> None:
        for writer, _ in self._writers:
            writer.close()
