"""Scaling table of sharded runs: throughput on N devices against N x the 1-device run, and
whether the members the runs share (the first --members, same seeds) logged the same metrics.

    python -m studies.trainer.scaling runs/scale/g1 runs/scale/g2 ... --members 8 --out scaling.json
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from opac2_jax.run import folder as rundir

WALL_CLOCK_KEYS = ("time", "perf/env_steps_per_s", "perf/updates_per_s")


def _records(run: Path, member: int) -> list[dict]:
    recs = rundir.read_records(rundir.member_dir(run, member), rundir.TRAIN_RECORDS)
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_KEYS} for r in recs]


def max_rel_diff(a: list[dict], b: list[dict]) -> float:
    """Largest |x - y| / max(|y|, 1e-3) over every shared finite metric of two members' records."""
    worst = 0.0
    for ra, rb in zip(a, b, strict=True):
        for k, y in rb.items():
            x = ra.get(k)
            if isinstance(y, (int, float)) and isinstance(x, (int, float)) and math.isfinite(y) and math.isfinite(x):
                worst = max(worst, abs(x - y) / max(abs(y), 1e-3))
    return worst


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", type=Path, help="run directories, the 1-device run first")
    p.add_argument("--members", type=int, default=8, help="members per device (and shared between runs)")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    rows, base = [], None
    for run in a.runs:
        cfg, timing = rundir.read_config(run), rundir.read_timing(run)
        n_members = len(cfg["members"])
        devices = n_members // a.members
        total = timing["env_steps_per_s"] * n_members
        row = {"run": str(run), "devices": devices, "members": n_members, "device": timing["device"],
               "train_s": timing["train_s"], "compile_s": timing["compile_s"],
               "env_steps_per_s_total": total, "updates_per_s_total": total * cfg["train_config"].get("utd", 1)}
        if base is None:
            base = row
        row["scaling_efficiency"] = total / (devices * base["env_steps_per_s_total"])
        row["shared_members_max_rel_diff"] = max(
            max_rel_diff(_records(run, k), _records(Path(base["run"]), k)) for k in range(a.members))
        rows.append(row)
        print(f"{devices} device(s): {total:,.0f} env-steps/s, efficiency {row['scaling_efficiency']:.3f}, "
              f"members 0-{a.members - 1} max rel diff vs 1 device {row['shared_members_max_rel_diff']:.2e}")
    a.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
