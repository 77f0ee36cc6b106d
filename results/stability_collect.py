"""Bring a device call's stability states home without ever stepping back.

    python results/stability_collect.py /work/.device/N [--into runs/stability]
    python results/stability_collect.py --record envs_mjx/stability_gpu.json --card "NVIDIA H100 80GB HBM3" \
        --command "bash results/bench_gpu.sh stability-start; ..."

A call returns `<env>.npz` (the state after its last chunk), `stability.tgz` (JSONs and logs) and
`xla_cache.tgz` (JAX's compilation cache of the stability programs, merged into the local one).
Each env's files replace the local ones only if they hold more steps, so a call on a fresh machine
that was not given the states, or an older result collected twice, cannot undo progress.
`--record` writes the summary the repo keeps: each env's latest row, marked finished or partial.

    python results/stability_collect.py --blocks <files_at>/stability_blocks.jsonl [--record-file envs_mjx/stability_gpu.json]

files the episode blocks of `python -m envs_mjx.stability_episodes` into that record (a block seen
before is refused, so nothing is counted twice) and rewrites its per-env totals.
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
    summary = {"command": command, "card": card, "date": time.strftime("%Y-%m-%d"), "runs": runs}
    if out.exists():  # the episode blocks filed there stay
        summary["blocks"] = json.loads(out.read_text()).get("blocks", [])
    out.write_text(json.dumps(with_totals(summary), indent=1) + "\n")
    return summary


RECORD = pathlib.Path("envs_mjx/stability_gpu.json")
BLOCK_KEYS = ("env", "seed", "episodes", "steps_done", "nonfinite_env_steps", "robot_z_min", "device")


def file_blocks(lines_path: pathlib.Path, record_path: pathlib.Path) -> dict:
    """The record with the call's blocks added and its totals redone; it is written only if all is well."""
    from envs_mjx import stability_episodes as se

    try:
        record = json.loads(record_path.read_text())
    except (OSError, ValueError) as e:
        sys.exit(f"{record_path}: cannot read the stability record ({e})")
    try:
        rows = [json.loads(x) for x in lines_path.read_text().splitlines() if x.strip()]
    except (OSError, ValueError) as e:
        sys.exit(f"{lines_path}: not a file of block summaries ({e})")
    seen = {(b["env"], b["seed"]) for b in record.get("blocks", [])}
    for r in rows:
        missing = [k for k in BLOCK_KEYS if k not in r]
        if missing or r["steps_done"] != se.EPISODE:
            sys.exit(f"{lines_path}: a row that is not a whole-episode block ({missing or r['steps_done']})")
        if r["env"] not in se.envs_mjx.ENV_NAMES or r["episodes"] < 1:
            sys.exit(f"{lines_path}: a row of an unknown env or no episodes ({r['env']}, {r['episodes']})")
        if (r["env"], r["seed"]) in seen:
            sys.exit(f"{lines_path}: block {r['env']} seed {r['seed']} is in {record_path} already; nothing filed")
        seen.add((r["env"], r["seed"]))
    record["blocks"] = record.get("blocks", []) + rows
    record_path.write_text(json.dumps(with_totals(record), indent=1) + "\n")
    return record


def with_totals(record: dict) -> dict:
    """`record` with its per-env totals, finished flag and note redone from its rows and blocks."""
    from envs_mjx import stability_episodes as se

    blocks = record.setdefault("blocks", [])
    envs = sorted({r["env"] for r in record.get("runs", [])} | {b["env"] for b in blocks})
    record["totals"] = [se.combine(record, e) for e in envs]
    record["finished"] = bool(envs) and all(t["episodes"] >= se.TARGET for t in record["totals"])
    record["block_cards"] = sorted({b["device"] for b in blocks})
    record["note"] = (f"64 envs x 10,000 steps = {se.TARGET} whole 1000-step episodes per env: 'runs' are the "
                      "continuous state-file run's latest rows (their whole episodes count), 'blocks' the "
                      "episode blocks of envs_mjx/stability_episodes.py, 'totals' both together"
                      + ("" if record["finished"] else "; not finished"))
    return record


def markdown(record: dict) -> str:
    """The record's totals as the table BENCHMARKS.md shows."""
    head = ("| env | episodes (of 640) | env-steps | non-finite | body z min-max (m) | lowest robot-geom centre (m) "
            "| max abs qvel | deepest floor contact (cm) | floor contacts > 1 cm / > 3 cm (env-steps counted) |\n"
            "|---|---|---|---|---|---|---|---|---|")
    rows = []
    for t in record.get("totals", []):
        n, below = t["floor_contact_env_steps_counted"], t["env_steps_floor_contact_below"]
        share = (f"{100 * below['-0.01'] / n:.2f} % / {100 * below['-0.03'] / n:.3f} % ({n:,})" if n else "not counted")
        deep = f"{-100 * t['deepest_floor_contact_m']:.2f}" if t["deepest_floor_contact_m"] is not None else "-"
        rows.append(f"| {t['env']} | {t['episodes']} | {t['env_steps']:,} | {t['nonfinite_env_steps']} | "
                    f"{t['robot_z_min']}-{t['robot_z_max']} | {t['lowest_robot_geom_centre_z']} | {t['max_abs_qvel']} | "
                    f"{deep} | {share} |")
    return "\n".join([head, *rows])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=pathlib.Path, nargs="?", help="the call's files_at folder")
    p.add_argument("--into", type=pathlib.Path, default=pathlib.Path("runs/stability"))
    p.add_argument("--record", type=pathlib.Path, help="write the run's summary JSON here (no src needed)")
    p.add_argument("--card", help="with --record: the GPU the run ran on, as nvidia-smi names it")
    p.add_argument("--command", help="with --record: the commands that produced the run")
    p.add_argument("--blocks", type=pathlib.Path, help="a call's stability_blocks.jsonl, filed into --record-file")
    p.add_argument("--record-file", type=pathlib.Path, default=RECORD)
    p.add_argument("--table", action="store_true", help="print --record-file's totals as a markdown table")
    a = p.parse_args()
    if a.table:
        try:
            print(markdown(with_totals(json.loads(a.record_file.read_text()))))
        except (OSError, ValueError) as e:
            sys.exit(f"{a.record_file}: cannot read the stability record ({e})")
        return
    if a.blocks is not None:
        r = file_blocks(a.blocks, a.record_file)
        for t in r["totals"]:
            print(f"{t['env']}: {t['episodes']} episodes, {t['nonfinite_env_steps']} non-finite, "
                  f"z {t['robot_z_min']}-{t['robot_z_max']}, deepest floor contact {t['deepest_floor_contact_m']}")
        return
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
