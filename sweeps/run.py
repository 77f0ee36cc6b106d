"""Expand a sweep file into runs of train.py; dry-run, shard, execute (skipping finished runs), analyse.

    python -m sweeps.run sweeps/main.toml --dry-run
    python -m sweeps.run sweeps/main.toml --out runs/sweeps            # sequential, resumes partial runs
    python -m sweeps.run sweeps/main.toml --shard 3/20                 # the 4th of 20 job-array slices
    python -m sweeps.run sweeps/main.toml --analyze                    # tables and plots of the figure
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import pathlib
import subprocess
import sys
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from opac2_jax.run import folder as rundir
from opac2_jax.run.checks import validate
from opac2_jax.run.flags import ConfigError, TrainConfig
from sweeps import estimate

ROOT = pathlib.Path(__file__).resolve().parents[1]  # the repository: sweeps run from a checkout
# The figures --dry-run prices runs from: training runs and benchmarks, and the rate table (sweeps/estimate.py).
DEFAULT_RESULTS = ROOT / "results"
DEFAULT_THROUGHPUT = DEFAULT_RESULTS / "trainer" / "throughput.json"
# Keys a sweep may set: every TrainConfig field except the run-directory plumbing.
ALLOWED = {f.name for f in dataclasses.fields(TrainConfig)} - {"out", "resume", "overwrite", "progress"}


class SweepError(ValueError):
    """A sweep file that cannot be run."""


@dataclasses.dataclass(frozen=True)
class Run:
    name: str
    settings: dict[str, Any]

    def args(self, run_dir: pathlib.Path) -> list[str]:
        out = []
        for k, v in sorted(self.settings.items()):
            flag = "--" + k.replace("_", "-")
            if isinstance(v, bool):
                out.append(flag if v else "--no-" + k.replace("_", "-"))
            else:
                out += [flag, str(v)]
        return out + ["--out", str(run_dir)]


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
        runs.append(Run(name=name, settings=settings))
    return doc, runs


def shard(runs: list[Run], spec: str | None) -> list[Run]:
    """Runs of slice i of n (0-based, round-robin) for a scheduler job array."""
    if spec is None:
        return runs
    try:
        i, n = (int(x) for x in spec.split("/"))
    except ValueError:
        raise SweepError(f"--shard expects i/n, got {spec!r}")
    if not (n > 0 and 0 <= i < n):
        raise SweepError(f"--shard {spec}: need 0 <= i < n")
    return runs[i::n]


def status(run_dir: pathlib.Path, total_steps: int) -> str:
    """'done', 'partial' (resumable) or 'new'."""
    timing = rundir.read_timing(run_dir)
    if timing is not None and timing.get("steps", 0) >= total_steps:
        return "done"
    if rundir.is_run_dir(run_dir) and rundir.checkpoints_dir(run_dir).exists():
        return "partial"
    return "new"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sweeps.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep", type=pathlib.Path)
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/sweeps"))
    p.add_argument("--dry-run", action="store_true", help="list the runs and their estimated device time")
    p.add_argument("--shard", help="i/n: run only slice i of n")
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
        runs = shard(runs, a.shard)
    except SweepError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    root = a.out / doc["name"]
    extra = a.extra.split()
    if a.analyze:
        dirs = [str(root / r.name) for r in runs if rundir.is_run_dir(root / r.name)]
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
        rows = [(r.name, status(root / r.name, TrainConfig(**r.settings).total_steps),
                 model.price(estimate.plan(r.settings, device, a.engine))) for r in runs]
        print("\n".join(estimate.report(f"{doc['name']}: {doc['figure']}", rows, device, a.engine)))
        return 0
    for r in runs:
        run_dir = root / r.name
        st = status(run_dir, TrainConfig(**r.settings).total_steps)
        if st == "done":
            print(f"skip (done): {r.name}")
            continue
        cmd = [sys.executable, str(ROOT / "train.py")]
        cmd += (["--resume", str(run_dir)] if st == "partial" else r.args(run_dir)) + extra
        print(("resume: " if st == "partial" else "run: ") + " ".join(cmd), flush=True)
        rc = subprocess.call(cmd)
        if rc:
            print(f"error: run {r.name} exited with {rc}", file=sys.stderr)
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
