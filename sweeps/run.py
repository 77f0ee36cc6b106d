"""Expand a sweep file into runs of train.py, packed into programs; dry-run, shard, execute (skipping
finished runs, resuming partial ones), analyse.

    python -m sweeps.run sweeps/main.toml --dry-run                    # the runs, the programs, their price
    python -m sweeps.run sweeps/main.toml --out runs/sweeps            # sequential; resumes partial runs
    python -m sweeps.run sweeps/main.toml --shard 3/6                  # the 4th of 6 job-array slices
    python -m sweeps.run sweeps/main.toml --analyze                    # tables and plots of the figure
    python -m sweeps.run sweeps/main.toml --no-pack ...                # every run in a train.py of its own

Runs that differ only in their env, on envs of one action size (Point and Car; Doggo apart), train as
one program, `train.py --env A,B,C`, each run's results in the folder it would have alone
(sweeps/programs.py gives the layout and the resume rules). --shard slices the groups of runs that
share a program (one line each in the dry run's programs), or the runs under --no-pack.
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
from opac2_jax.run.flags import ConfigError, TrainConfig
from sweeps import estimate
from sweeps.programs import Group, Run, SweepError, group_status, groups, run_status, steps

ROOT = pathlib.Path(__file__).resolve().parents[1]  # the repository: sweeps run from a checkout
# The figures --dry-run prices runs from: training runs and benchmarks, and the rate table (sweeps/estimate.py).
DEFAULT_RESULTS = ROOT / "results"
DEFAULT_THROUGHPUT = DEFAULT_RESULTS / "trainer" / "throughput.json"
# Keys a sweep may set: every TrainConfig field except the run-directory plumbing and the machine's
# compilation cache (--compile-cache of this command).
ALLOWED = {f.name for f in dataclasses.fields(TrainConfig)} - {"out", "resume", "overwrite", "progress",
                                                               "compile_cache"}
T = TypeVar("T")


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
        if k == "compile_cache":
            raise SweepError(f"{path}: 'compile_cache' is the machine's, not the sweep's: pass --compile-cache "
                             "to python -m sweeps.run")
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


def shard(items: Sequence[T], spec: str | None) -> list[T]:
    """Slice i of n (0-based, round-robin) of the groups or runs, for a scheduler job array."""
    if spec is None:
        return list(items)
    try:
        i, n = (int(x) for x in spec.split("/"))
    except ValueError:
        raise SweepError(f"--shard expects i/n, got {spec!r}")
    if not (n > 0 and 0 <= i < n):
        raise SweepError(f"--shard {spec}: need 0 <= i < n")
    return list(items[i::n])


def owned(all_groups: Sequence[Group], spec: str | None, pack: bool) -> set[str]:
    """Names of the groups (packing) or runs (--no-pack) of this shard: a group's program, when it
    resumes under --no-pack, belongs to the shard of its first run."""
    units = all_groups if pack else [Group((r,)) for g in all_groups for r in g.runs]
    return {u.name for u in shard(units, spec)}


def shard_runs(all_groups: Sequence[Group], mine: set[str], pack: bool) -> list[tuple[Group, Run]]:
    """This shard's runs, each with its group."""
    return [(g, r) for g in all_groups for r in g.runs if (g.name if pack else r.name) in mine]


def dry_run(a: argparse.Namespace, doc: dict[str, Any], all_groups: Sequence[Group], mine: set[str],
            root: pathlib.Path) -> list[str]:
    """This shard's runs priced one by one (measured, derived or n/a), then its programs by the
    throughput model, and its price with every run alone against packed."""
    model = estimate.Model.fit(estimate.load(a.results, a.throughput))
    device = a.device or estimate.default_device(model.data)
    pack = not a.no_pack
    runs = shard_runs(all_groups, mine, pack)
    plans = {r.name: estimate.plan(r.settings, device, a.engine) for _, r in runs}

    def cost(rs: Sequence[Run]) -> estimate.ProgramCost:
        return estimate.program_cost([plans[r.name] for r in rs])

    lines = estimate.report(f"{doc['name']}: {doc['figure']}",
                            [(r.name, run_status(g, r, root), model.price(plans[r.name])) for g, r in runs],
                            device, a.engine)
    together = [[r for g2, r in runs if g2 is g] for g in all_groups]
    if pack:
        listed = [(g.name, group_status(g, root), cost(g.runs)) for g in all_groups if g.name in mine]
    else:
        listed = [(r.name, run_status(g, r, root), cost([r])) for g, r in runs]
    return lines + [""] + estimate.program_report(listed, unpacked=[cost([r]) for _, r in runs],
                                                  packed=[cost(rs) for rs in together if rs])


def train(all_groups: Sequence[Group], mine: set[str], root: pathlib.Path, pack: bool, extra: Sequence[str]) -> int:
    """Every unfinished run of this shard through train.py, one process per program; the first
    failure's exit status."""
    for g in all_groups:
        if pack and g.name not in mine:
            continue
        done, todo = steps(g, root, pack)
        for r in done:
            if pack or r.name in mine:
                print(f"skip (done): {r.name}")
        for s in todo:
            if not pack and s.runs[0].name not in mine:
                continue
            cmd = s.command(extra)
            print(f"{s.describe()}: " + " ".join(cmd), flush=True)
            rc = subprocess.call(cmd)
            if rc:
                print(f"error: {s.describe()} exited with {rc}", file=sys.stderr)
                return rc
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sweeps.run", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sweep", type=pathlib.Path)
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/sweeps"))
    p.add_argument("--dry-run", action="store_true", help="list the runs and programs and their estimated device time")
    p.add_argument("--shard", help="i/n: only slice i of n of the groups (of the runs under --no-pack)")
    p.add_argument("--no-pack", action="store_true",
                   help="train every run in a process of its own (a program already under way still resumes whole)")
    p.add_argument("--analyze", action="store_true", help="make the figure's tables and plots from finished runs")
    p.add_argument("--throughput", type=pathlib.Path, default=DEFAULT_THROUGHPUT,
                   help="rate table for --dry-run (format: results/trainer/throughput.json)")
    p.add_argument("--results", type=pathlib.Path, default=DEFAULT_RESULTS,
                   help="training runs and benchmarks that --dry-run prices from")
    p.add_argument("--device", choices=("H200", "H100"), help="card to price for (default: the one with most figures)")
    p.add_argument("--engine", choices=estimate.ENGINES, default="warp",
                   help="physics engine to price for where a run does not name one (auto picks warp on a CUDA GPU)")
    p.add_argument("--extra", default="", help="extra train.py flags, e.g. --extra='--total-steps 20000'")
    p.add_argument("--compile-cache", default=None,
                   help="train.py's --compile-cache for every run: a folder, or off (default: train.py's, "
                        "$OPAC2_JAX_CACHE_DIR or the user's cache folder)")
    a = p.parse_args(argv)
    try:
        doc, runs = load(a.sweep)
        all_groups = groups(runs)
        mine = owned(all_groups, a.shard, not a.no_pack)
        root = a.out / doc["name"]
        if a.analyze:
            return analyze(doc, all_groups, mine, root, not a.no_pack)
        if a.dry_run:
            print("\n".join(dry_run(a, doc, all_groups, mine, root)))
            return 0
        extra = a.extra.split() + (["--compile-cache", a.compile_cache] if a.compile_cache is not None else [])
        return train(all_groups, mine, root, not a.no_pack, extra)
    except (SweepError, rundir.RunDirError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def analyze(doc: dict[str, Any], all_groups: Sequence[Group], mine: set[str], root: pathlib.Path, pack: bool) -> int:
    """The figure's tables and plots from this shard's run folders that hold a run."""
    dirs = [str(g.run_dir(root, r)) for g, r in shard_runs(all_groups, mine, pack) if rundir.is_run_dir(g.run_dir(root, r))]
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


if __name__ == "__main__":
    sys.exit(main())
