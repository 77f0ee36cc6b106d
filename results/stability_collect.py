"""Bring a device call's stability states home without ever stepping back.

    python results/stability_collect.py /work/.device/N [--into runs/stability]
    python results/stability_collect.py --record envs_mjx/stability_gpu_h100.json --card "NVIDIA H100 80GB HBM3" \
        --command "bash results/bench_gpu.sh stability-start; ..."

A call returns `<env>.npz` (the state after its last chunk), `stability.tgz` (JSONs and logs) and
`xla_cache.tgz` (JAX's compilation cache of the stability programs, merged into the local one).
Each env's files replace the local ones only if they hold more steps, so a call on a fresh machine
that was not given the states, or an older result collected twice, cannot undo progress.
`--record` writes the summary the repo keeps: each env's latest row, marked finished or partial.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys
import tarfile
import tempfile
import time

import numpy as np


def steps_in(npz: pathlib.Path) -> int:
    """Steps done in a state file; -1 for a missing one. A corrupt file stops everything."""
    if not npz.exists():
        return -1
    try:
        with np.load(npz) as f:
            return int(json.loads(str(f["summary"]))["steps_done"])
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same one-line refusal
        sys.exit(f"{npz}: not a stability state file ({type(e).__name__}: {e})")


def collect(src: pathlib.Path, into: pathlib.Path) -> list[str]:
    into.mkdir(parents=True, exist_ok=True)
    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        if (src / "stability.tgz").exists():
            with tarfile.open(src / "stability.tgz") as t:
                t.extractall(tmp, filter="data")
        for npz in sorted(p for p in src.glob("*.npz") if not p.name.endswith(".tmp.npz")):  # not a save cut short
            env, new, old = npz.stem, steps_in(npz), steps_in(into / npz.name)
            if new <= old:
                lines.append(f"{env}: kept the local state ({old} steps; the call's has {new})")
                continue
            shutil.copyfile(npz, into / npz.name)
            for ext in (".json", ".log"):
                f = tmp / "stability" / (env + ext)
                if f.exists():
                    shutil.copyfile(f, into / f.name)
            lines.append(f"{env}: {old if old >= 0 else 'no'} -> {new} steps")
    if (src / "xla_cache.tgz").exists():  # entries are named by their content's hash: merging is safe
        with tarfile.open(src / "xla_cache.tgz") as t:
            t.extractall(into, filter="data")
        lines.append(f"compilation cache: {len(list((into / 'xla_cache').glob('*')))} entries")
    return lines


def record(into: pathlib.Path, out: pathlib.Path, card: str, command: str) -> dict:
    """The repo's summary of the run so far; an env without a row is an error, not a silent gap."""
    runs, missing = [], []
    for js in sorted(into.glob("*.json")):
        rows = json.loads(js.read_text())
        if not rows:
            missing.append(js.stem)
            continue
        runs.append(rows[-1])
    if missing or not runs:
        sys.exit(f"{into}: no stability rows for {', '.join(missing) or 'any env'}")
    done = all(r["steps_done"] >= r["steps_asked"] for r in runs)
    summary = {"command": command, "card": card, "date": time.strftime("%Y-%m-%d"),
               "finished": done,
               "note": "every env reached its asked steps" if done else
                       "partial: the states are kept in runs/stability and the run goes on from them",
               "runs": runs}
    out.write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=pathlib.Path, nargs="?", help="the call's files_at folder")
    p.add_argument("--into", type=pathlib.Path, default=pathlib.Path("runs/stability"))
    p.add_argument("--record", type=pathlib.Path, help="write the run's summary JSON here (no src needed)")
    p.add_argument("--card", help="with --record: the GPU the run ran on, as nvidia-smi names it")
    p.add_argument("--command", help="with --record: the commands that produced the run")
    a = p.parse_args()
    if a.src is None and not a.record:
        p.error("give the call's files_at folder, or --record")
    if a.record and not (a.card and a.command):
        p.error("--record needs --card and --command")
    if a.src is not None:  # first the call's states, so a record written with them includes them
        if not a.src.is_dir():
            p.error(f"{a.src} is not a folder")
        if not list(a.src.glob("*.npz")):
            p.error(f"{a.src} holds no state files (<env>.npz)")
        print("\n".join(collect(a.src, a.into)))
    if a.record:
        r = record(a.into, a.record, a.card, a.command)
        print(f"{a.record}: {len(r['runs'])} envs, {'finished' if r['finished'] else 'partial'}")


if __name__ == "__main__":
    main()
