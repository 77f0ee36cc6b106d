"""Append-only metric files (JSONL + CSV per member), trimmed to a checkpoint on resume.

One record is one line. A run killed mid-write leaves at most a torn last line; `trim` removes it,
and any record past the resumed step, so files never hold duplicated or torn records.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import pathlib
from typing import Any, Iterable, Mapping


def _clean(value: Any) -> Any:
    v = float(value)
    return None if math.isnan(v) or math.isinf(v) else v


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
        """Write one record to both files and flush, so a crash loses at most this line."""
        row = {k: _clean(v) if k not in ("step",) else int(v) for k, v in record.items()}
        with self.jsonl.open("a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())
        new_file = self._columns is None
        if new_file:
            self._columns = list(row)
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        if new_file:
            writer.writerow(self._columns)
        writer.writerow(["" if row.get(c) is None else row.get(c) for c in self._columns])
        with self.csv.open("a") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())

    def trim(self, max_step: int) -> int:
        """Drop torn lines and records with step > max_step; returns the records kept."""
        kept = [r for r in read_jsonl(self.jsonl) if r.get("step", 0) <= max_step]
        _atomic_write(self.jsonl, "".join(json.dumps(r) + "\n" for r in kept))
        if kept:
            cols = self._columns or list(kept[0])
            buf = io.StringIO()
            writer = csv.writer(buf, lineterminator="\n")
            writer.writerow(cols)
            for r in kept:
                writer.writerow(["" if r.get(c) is None else r.get(c) for c in cols])
            _atomic_write(self.csv, buf.getvalue())
            self._columns = cols
        else:
            if self.csv.exists():
                self.csv.unlink()
            self._columns = None
        return len(kept)


def read_jsonl(path: pathlib.Path) -> list[dict]:
    """All complete records of a JSONL file; a torn or unparsable line ends the read."""
    if not path.exists():
        return []
    out = []
    with path.open() as f:
        for line in f:
            if not line.endswith("\n"):
                break
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                break
    return out


def _atomic_write(path: pathlib.Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class RunWriter:
    """Per-member metric files under RUN_DIR/members/<k>/, plus optional TensorBoard.

    A process writes only the members it holds (`members`); `owner.json` says which process that
    was, so several hosts of one jax.distributed run never write the same file.
    """

    def __init__(self, run_dir: pathlib.Path, members: int | Iterable[int], tensorboard: bool = False,
                 process: int = 0):
        self.run_dir = run_dir
        self.members = list(range(members)) if isinstance(members, int) else list(members)
        self.train: list[RecordFile] = []
        self.eval: list[RecordFile] = []
        for k in self.members:
            d = run_dir / "members" / str(k)
            d.mkdir(parents=True, exist_ok=True)
            _atomic_write(d / "owner.json", json.dumps({"process": process}) + "\n")
            self.train.append(RecordFile(d, "metrics"))
            self.eval.append(RecordFile(d, "eval"))
        self._tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter  # optional dependency
            self._tb = [SummaryWriter(str(run_dir / "tensorboard" / str(k))) for k in self.members]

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
        for f in self.train + self.eval:
            f.trim(max_step)

    def close(self) -> None:
        if self._tb is not None:
            for w in self._tb:
                w.close()
