"""Bring a device call's stability states home without ever stepping back.

    python results/stability_collect.py /work/.device/N [--into runs/stability]

A call returns `<env>.npz` (the state after its last chunk) and `stability.tgz` (JSONs and logs).
Each env's files replace the local ones only if they hold more steps, so a call on a fresh machine
that was not given the states, or an older result collected twice, cannot undo progress.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys
import tarfile
import tempfile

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
        for npz in sorted(src.glob("*.npz")):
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
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=pathlib.Path, help="the call's files_at folder")
    p.add_argument("--into", type=pathlib.Path, default=pathlib.Path("runs/stability"))
    a = p.parse_args()
    if not a.src.is_dir():
        p.error(f"{a.src} is not a folder")
    if not list(a.src.glob("*.npz")):
        p.error(f"{a.src} holds no state files (<env>.npz)")
    print("\n".join(collect(a.src, a.into)))


if __name__ == "__main__":
    main()
