"""Expand a sweep file into runs of train.py, pack them into programs; dry-run, shard, execute
(skipping finished programs), analyse.

    python -m sweeps.run sweeps/main.toml --dry-run
    python -m sweeps.run sweeps/main.toml --out runs/sweeps            # sequential, resumes partial programs
    python -m sweeps.run sweeps/main.toml --shard 3/6                  # the 4th of 6 job-array slices
    python -m sweeps.run sweeps/main.toml --analyze                    # tables and plots of the figure

Runs that differ only in their env, on envs of one action size (Point and Car; Doggo apart), train
as the tasks of one program, `train.py --env A,B,C`; `--no-pack` trains every run alone. Under
`--out OUT`, with ROOT = OUT/<sweep name>:

    ROOT/<run name>/                                   a run trained alone (e.g. ROOT/opac2/DoggoGoal2)
    ROOT/_programs/<run name but env>/<A+B+C>/         a packed program: program.json, checkpoints/
    ROOT/_programs/<run name but env>/<A+B+C>/<A>/     and each of its runs' folders

A program is done when every run folder's timing.json reaches total_steps, partial (resumed with
`train.py --resume` of its folder) when its checkpoints exist. Which runs pack together depends on
the sweep file alone, so every shard of a job array agrees on the programs; the same --no-pack must
be given to every call of one sweep, as the folders differ.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import pathlib
import subprocess
import sys
from typing import Any, Sequence, TypeVar

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from opac2_jax.run import folder as rundir
from opac2_jax.run.checks import validate
from opac2_jax.run.flags import TEST_ENVS, ConfigError, TrainConfig
from sweeps import estimate

ROOT = pathlib.Path(__file__).resolve().parents[1]  # the repository: sweeps run from a checkout
# The figures --dry-run prices runs from: training runs and benchmarks, and the rate table (sweeps/estimate.py).
DEFAULT_RESULTS = ROOT / "results"
DEFAULT_THROUGHPUT = DEFAULT_RESULTS / "trainer" / "throughput.json"
# Keys a sweep may set: every TrainConfig field except the run-directory plumbing.
ALLOWED = {f.name for f in dataclasses.fields(TrainConfig)} - {"out", "resume", "overwrite", "progress"}
PROGRAMS = "_programs"  # the packed programs' folders, under the sweep's root
T = TypeVar("T")


class SweepError(ValueError):
    """A sweep file that cannot be run."""


@dataclasses.dataclass(frozen=True)
class Run:
    name: str
    settings: dict[str, Any]
    keys: tuple[str, ...] = ()  # the grid keys the parts of its name stand for, in order

    def args(self, run_dir: pathlib.Path) -> list[str]:
        out = []
        for k, v in sorted(self.settings.items()):
            flag = "--" + k.replace("_", "-")
            if isinstance(v, bool):
                out.append(flag if v else "--no-" + k.replace("_", "-"))
            else:
                out += [flag, str(v)]
        return out + ["--out", str(run_dir)]

    def parts(self) -> list[tuple[str, str]]:
        """(grid key, part of the name) pairs."""
        return list(zip(self.keys, self.name.split("/")))


@dataclasses.dataclass(frozen=True)
class Program:
    """One train.py process: one run, or runs that differ only in env packed as its tasks."""

    runs: tuple[Run, ...]

    @property
    def packed(self) -> bool:
        return len(self.runs) > 1

    @property
    def envs(self) -> list[str]:
        return [str(r.settings["env"]) for r in self.runs]

    @property
    def settings(self) -> dict[str, Any]:
        """Its runs' settings with --env the comma list of their envs."""
        return {**self.runs[0].settings, **({"env": ",".join(self.envs)} if self.packed else {})}

    @property
    def name(self) -> str:
        """Its run's name, or its runs' with their envs in braces: 'opac2/{PointGoal2,CarGoal2}'."""
        if not self.packed:
            return self.runs[0].name
        envs = "{" + ",".join(self.envs) + "}"
        return "/".join(envs if k == "env" else part for k, part in self.runs[0].parts())

    @property
    def total_steps(self) -> int:
        return TrainConfig(**self.settings).total_steps

    def folder(self, root: pathlib.Path) -> pathlib.Path:
        """train.py's --out: a run's own folder, or ROOT/_programs/<name but env>/<envs joined by '+'>."""
        if not self.packed:
            return root / self.runs[0].name
        return root.joinpath(PROGRAMS, *(part for k, part in self.runs[0].parts() if k != "env"), "+".join(self.envs))

    def run_dirs(self, root: pathlib.Path) -> list[pathlib.Path]:
        """Its runs' folders (what --analyze reads): the program's task folders <folder>/<env> when packed."""
        return [self.folder(root) / env for env in self.envs] if self.packed else [self.folder(root)]

    def args(self, root: pathlib.Path) -> list[str]:
        return Run(self.name, self.settings).args(self.folder(root))


def load(path: pathlib.Path) -> tuple[dict[str, Any], list[Run]]:
    """Parse and check a sweep file; every run is validated as train.py would."""
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"{path}: no such sweep file")
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})")
    for key in ("name", "figure", "grid"):
        if key not in doc:
            raise SweepError(f"{path}: missing '{key}'")
    unknown = set(doc) - {"name", "figure", "defaults", "grid", "analyze"}
    if unknown:
        raise SweepError(f"{path}: unknown section(s) {sorted(unknown)}")
    defaults = dict(doc.get("defaults", {}))
    grid = doc["grid"]
    for k, v in list(defaults.items()) + list(grid.items()):
        if k not in ALLOWED:
            raise SweepError(f"{path}: '{k}' is not a train.py setting")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise SweepError(f"{path}: grid '{k}' must be a non-empty list")
    keys = sorted(grid)
    runs = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        settings = {**defaults, **dict(zip(keys, combo))}
        name = "/".join(f"{k}={v}" if k not in ("env", "algo") else str(v) for k, v in zip(keys, combo))
        try:
            validate(TrainConfig(**settings))
        except (ConfigError, TypeError) as exc:
            raise SweepError(f"{path}: run {name}: {exc}")
        runs.append(Run(name=name, settings=settings, keys=tuple(keys)))
    return doc, runs


def pack_key(run: Run) -> tuple:
    """What a run must share with others to train in one program with them: every setting but env,
    and its env's action size; a run whose env is not a grid key, or is the toy task, trains alone."""
    import envs_mjx

    env = str(run.settings.get("env", TrainConfig().env))
    if "env" not in run.keys or "," in env or env in TEST_ENVS:
        return ("alone", run.name)
    rest = tuple(sorted((k, repr(v)) for k, v in run.settings.items() if k != "env"))
    return (rest, envs_mjx.action_size(env))


def pack(runs: Sequence[Run], enabled: bool = True) -> list[Program]:
    """The programs of a sweep, in the order of their first run: runs of one pack_key together, or
    every run alone when packing is off."""
    groups: dict[Any, list[Run]] = {}
    for i, r in enumerate(runs):
        groups.setdefault(pack_key(r) if enabled else i, []).append(r)
    return [Program(tuple(g)) for g in groups.values()]


def shard(items: Sequence[T], spec: str | None) -> list[T]:
    """Slice i of n (0-based, round-robin) of the programs (or runs) for a scheduler job array."""
    if spec is None:
        return list(items)
    try:
        i, n = (int(x) for x in spec.split("/"))
    except ValueError:
        raise SweepError(f"--shard expects i/n, got {spec!r}")
    if not (n > 0 and 0 <= i < n):
        raise SweepError(f"--shard {spec}: need 0 <= i < n")
    return list(items[i::n])


def _finished(run_dir: pathlib.Path, total_steps: int) -> bool:
    timing = rundir.read_timing(run_dir)
    return timing is not None and timing.get("steps", 0) >= total_steps


def status(run_dir: pathlib.Path, total_steps: int) -> str:
    """'done', 'partial' (resumable) or 'new'."""
    if _finished(run_dir, total_steps):
        return "done"
    if rundir.is_run_dir(run_dir) and rundir.checkpoints_dir(run_dir).exists():
        return "partial"
    return "new"


def program_status(program: Program, root: pathlib.Path) -> str:
    """A run's status alone; a packed program is 'done' when every task folder has reached total_steps,
    'partial' when its program.json and checkpoints exist."""
    folder = program.folder(root)
    if not program.packed:
        return status(folder, program.total_steps)
    if all(_finished(d, program.total_steps) for d in program.run_dirs(root)):
        return "done"
    if rundir.is_program_dir(folder) and rundir.checkpoints_dir(folder).exists():
        return "partial"
    return "new"


def command(program: Program, root: pathlib.Path, st: str, extra: Sequence[str] = ()) -> list[str]:
    """train.py's command line for a program of status `st`: a fresh run, or the resume of its folder."""
    args = ["--resume", str(program.folder(root))] if st == "partial" else program.args(root)
    return [sys.executable, str(ROOT / "train.py"), *args, *extra]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sweeps.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep", type=pathlib.Path)
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/sweeps"))
    p.add_argument("--dry-run", action="store_true", help="list the runs and their estimated device time")
    p.add_argument("--shard", help="i/n: run only slice i of n of the programs")
    p.add_argument("--no-pack", action="store_true",
                   help="train every run alone rather than the runs that differ only in env as one program")
    p.add_argument("--analyze", action="store_true", help="make the figure's tables and plots from finished runs")
    p.add_argument("--throughput", type=pathlib.Path, default=DEFAULT_THROUGHPUT,
                   help="rate table for --dry-run (format: results/trainer/throughput.json)")
    p.add_argument("--results", type=pathlib.Path, default=DEFAULT_RESULTS,
                   help="training runs and benchmarks that --dry-run prices from")
    p.add_argument("--device", choices=("H200", "H100"), help="card to price for (default: the one with most figures)")
    p.add_argument("--engine", choices=estimate.ENGINES, default="warp",
                   help="physics engine to price for where a run does not name one (auto picks warp on a CUDA GPU)")
    p.add_argument("--extra", default="", help="extra train.py flags, e.g. --extra='--total-steps 20000'")
    a = p.parse_args(argv)
    try:
        doc, runs = load(a.sweep)
        programs = shard(pack(runs, not a.no_pack), a.shard)
    except SweepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    root = a.out / doc["name"]
    extra = a.extra.split()
    if a.analyze:
        dirs = [str(d) for p in programs for d in p.run_dirs(root) if rundir.is_run_dir(d)]
        if not dirs:
            print(f"error: no finished runs under {root}", file=sys.stderr)
            return 2
        out = root / "_figure"
        for mod in ("opac2_jax.analysis", "opac2_jax.plot"):
            rc = subprocess.call([sys.executable, "-m", mod, *dirs, "--out", str(out)])
            if rc:
                return rc
        print(f"{doc['figure']}: written to {out}")
        return 0
    if a.dry_run:
        model = estimate.Model.fit(estimate.load(a.results, a.throughput))
        device = a.device or estimate.default_device(model.data)
        rows = [(p.name, program_status(p, root),
                 model.price_program([estimate.plan(r.settings, device, a.engine) for r in p.runs])) for p in programs]
        print("\n".join(estimate.report(f"{doc['name']}: {doc['figure']}", rows, device, a.engine,
                                         runs=sum(len(p.runs) for p in programs))))
        return 0
    for p in programs:
        st = program_status(p, root)
        if st == "done":
            print(f"skip (done): {p.name}")
            continue
        cmd = command(p, root, st, extra)
        print(("resume: " if st == "partial" else "run: ") + " ".join(cmd), flush=True)
        rc = subprocess.call(cmd)
        if rc:
            print(f"error: {'program' if p.packed else 'run'} {p.name} exited with {rc}", file=sys.stderr)
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
