"""File a run's stability blocks into the repo's record, and show its totals.

    python -m studies.envs.stability_collect --blocks OUT/stability_blocks.jsonl [--record-file results/envs/stability_gpu.json]
    python -m studies.envs.stability_collect --table [--record-file ...]

`--blocks` files the episode blocks of `python -m studies.envs.stability_episodes` into the record (a
block seen before is refused, so nothing is counted twice; any refusal leaves the record as it was)
and redoes its per-env totals. `--table` prints those totals as the markdown table of docs/fidelity.md.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import envs_mjx
from studies.envs import stability_episodes as se

RECORD = pathlib.Path("results/envs/stability_gpu.json")
BLOCK_KEYS = ("env", "seed", "episodes", "steps_done", "nonfinite_env_steps", "robot_z_min", "device")


def file_blocks(lines_path: pathlib.Path, record_path: pathlib.Path) -> dict:
    """The record with the call's blocks added and its totals redone; it is written only if all is well."""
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
        if r["env"] not in envs_mjx.ENV_NAMES or r["episodes"] < 1:
            sys.exit(f"{lines_path}: a row of an unknown env or no episodes ({r['env']}, {r['episodes']})")
        if (r["env"], r["seed"]) in seen:
            sys.exit(f"{lines_path}: block {r['env']} seed {r['seed']} is in {record_path} already; nothing filed")
        seen.add((r["env"], r["seed"]))
    record["blocks"] = record.get("blocks", []) + rows
    record_path.write_text(json.dumps(with_totals(record), indent=1) + "\n")
    return record


def with_totals(record: dict) -> dict:
    """`record` with its per-env totals, finished flag and note redone from its rows and blocks."""
    blocks = record.setdefault("blocks", [])
    envs = sorted({r["env"] for r in record.get("runs", [])} | {b["env"] for b in blocks})
    record["totals"] = [se.combine(record, e) for e in envs]
    record["finished"] = bool(envs) and all(t["episodes"] >= se.TARGET for t in record["totals"])
    record["block_cards"] = sorted({b["device"] for b in blocks})
    record["note"] = (f"64 envs x 10,000 steps = {se.TARGET} whole 1000-step episodes per env: 'runs' are the "
                      "continuous state-file run's latest rows (their whole episodes count), 'blocks' the "
                      "episode blocks of studies/envs/stability_episodes.py, 'totals' both together"
                      + ("" if record["finished"] else "; not finished"))
    return record


def markdown(record: dict) -> str:
    """The record's totals as the table docs/fidelity.md shows."""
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
    p.add_argument("--blocks", type=pathlib.Path, help="a call's stability_blocks.jsonl, filed into --record-file")
    p.add_argument("--record-file", type=pathlib.Path, default=RECORD)
    p.add_argument("--table", action="store_true", help="print --record-file's totals as a markdown table")
    a = p.parse_args()
    if (a.blocks is None) == (not a.table):
        p.error("give --blocks FILE or --table")
    if a.blocks is not None:
        r = file_blocks(a.blocks, a.record_file)
        for t in r["totals"]:
            print(f"{t['env']}: {t['episodes']} episodes, {t['nonfinite_env_steps']} non-finite, "
                  f"z {t['robot_z_min']}-{t['robot_z_max']}, deepest floor contact {t['deepest_floor_contact_m']}")
        return
    try:
        print(markdown(with_totals(json.loads(a.record_file.read_text()))))
    except (OSError, ValueError) as e:
        sys.exit(f"{a.record_file}: cannot read the stability record ({e})")


if __name__ == "__main__":
    main()
