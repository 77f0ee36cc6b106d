"""What a GPU-minute buys, from the run folders of `bash studies/launch/bench_gpu.sh throughput`: member
env-steps per second over each way of running the same work's whole wall (start-up, compile, training,
evaluation), measured at the job's budget and projected to a full-length run.

    python -m studies.trainer.throughput_summary collect runs/throughput [--updates update_members.json] --out throughput_runs.json
    python -m studies.trainer.throughput_summary table throughput_runs.json --out results/trainer/throughput_runs.md

The folder holds one folder per arm (`<mode>_<precision>`: `serial_tf32`, `packed_highest`, ...), and in
it, per train.py process, `<label>.run.json` (written by the launcher: rc, wall_ms, command, ...)
beside the process's `--out` folder `<label>/`. A process's run folders are every folder with a
config.json under `<label>/` or beside it named `<label>*` (a packed process writes one per task);
their members add up, and their timing.json, written by the one process, give its compile, train and
eval seconds (the largest of the copies).

Projection to --target-steps per member, per process: the same start-up and compile, the training at
the steady rate of its chunks (the median env-steps/s of the records after the first, which holds the
first call), and one evaluation at the measured cost for every --eval-every steps (every run ends with
one). `restart_<precision>` holds the warm restart: its compile_s is a compile from the cache. A process
stopped before its --total-steps (the launcher's deadline) says `cut_short`. With --updates, the
update-alone rows (`studies.trainer.update_profile`) come along, with member-updates per second.
`table` turns that JSON into the Markdown tables of results/trainer/. Pure Python: reads JSON only."""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import re
import statistics
import sys
from typing import Any, Iterable, Optional

from studies.trainer.train_proc import read_json

TARGET_STEPS = 1_000_000


def _lines(path: pathlib.Path) -> list[dict]:
    """The complete JSON records of a jsonl file (a torn last line is left out)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def run_folders(label_dir: pathlib.Path) -> list[pathlib.Path]:
    """The run folders a process wrote: folders holding config.json under its --out or beside it."""
    roots = [label_dir] + sorted(p for p in label_dir.parent.glob(label_dir.name + "*")
                                 if p.is_dir() and p != label_dir)
    found = []
    for root in roots:
        found += sorted(c.parent for c in root.rglob("config.json"))
    return list(dict.fromkeys(found))


def steady_rate(folder: pathlib.Path) -> Optional[float]:
    """Median env-steps/s per member of the training records after the first (None with fewer than two)."""
    rates = [r["perf/env_steps_per_s"] for r in _lines(folder / "members" / "0" / "metrics.jsonl")[1:]
             if isinstance(r.get("perf/env_steps_per_s"), (int, float))]
    return statistics.median(rates) if rates else None


def read_process(meta_path: pathlib.Path) -> dict[str, Any]:
    """One train.py process: the launcher's record with what its run folders say."""
    meta = read_json(meta_path) or {}
    label = meta.get("label", meta_path.name[:-len(".run.json")])
    out: dict[str, Any] = {"label": label, "rc": meta.get("rc"), "wall_s": meta.get("wall_ms", 0) / 1000.0,
                           "command": meta.get("command", ""), "cache_entries_before": meta.get("cache_entries_before")}
    folders = run_folders(meta_path.parent / label)
    configs = [read_json(f / "config.json") or {} for f in folders]
    timings = [t for t in (read_json(f / "timing.json") for f in folders) if t]
    if meta.get("rc") != 0 or not timings:
        out["error"] = f"exit {meta.get('rc')}" + ("" if timings else ", no timing.json")
        return out
    first = folders[0]
    tc = configs[0].get("train_config", {})
    evaluations = len(_lines(first / "members" / "0" / "eval.jsonl"))
    out.update(
        envs=[c.get("env") for c in configs], members=sum(len(c.get("members", [])) for c in configs),
        engine=sorted({str(c.get("engine")) for c in configs}), precision=configs[0].get("matmul_precision"),
        device=timings[0].get("device"), steps_per_member=min(int(t.get("steps", 0)) for t in timings),
        num_envs=tc.get("num_envs"), eval_every=tc.get("eval_every", 0), evaluations=evaluations,
        steady_env_steps_per_s=steady_rate(first),
        **{k: max(float(t.get(k, 0.0)) for t in timings) for k in ("compile_s", "train_s", "eval_s")})
    asked = re.search(r"--total-steps (\d+)", out["command"])
    out["cut_short"] = bool(asked) and out["steps_per_member"] < int(asked.group(1))
    out["other_s"] = max(0.0, out["wall_s"] - out["compile_s"] - out["train_s"] - out["eval_s"])
    out["member_env_steps"] = out["members"] * out["steps_per_member"]
    out["member_env_steps_per_s"] = out["member_env_steps"] / out["wall_s"] if out["wall_s"] else None
    return out


def project(process: dict[str, Any], target_steps: int) -> dict[str, float]:
    """The process's wall at `target_steps` per member (see the module docstring)."""
    steps = process["steps_per_member"]
    rate = process["steady_env_steps_per_s"] or (steps / process["train_s"] if process["train_s"] else None)
    train_s = target_steps / rate if rate else math.nan
    per_eval = process["eval_s"] / process["evaluations"] if process["evaluations"] else 0.0
    evals = math.ceil(target_steps / process["eval_every"]) if process["eval_every"] else 0
    return {"wall_s": process["other_s"] + process["compile_s"] + train_s + evals * per_eval,
            "compile_s": process["compile_s"], "train_s": train_s, "eval_s": evals * per_eval,
            "other_s": process["other_s"], "member_env_steps": process["members"] * target_steps}


def _totals(parts: Iterable[dict[str, float]]) -> dict[str, float]:
    parts = list(parts)
    keys = ("wall_s", "compile_s", "train_s", "eval_s", "other_s", "member_env_steps")
    out = {k: sum(p[k] for p in parts) for k in keys}
    out["member_env_steps_per_s"] = out["member_env_steps"] / out["wall_s"] if out["wall_s"] else None
    for k in ("compile_s", "eval_s"):
        out[k.replace("_s", "_share")] = out[k] / out["wall_s"] if out["wall_s"] else None
    return out


def summarize_arm(arm_dir: pathlib.Path, target_steps: int) -> dict[str, Any]:
    """An arm: its processes, its measured totals and its totals projected to `target_steps`."""
    mode, _, precision = arm_dir.name.partition("_")
    processes = [read_process(p) for p in sorted(arm_dir.glob("*.run.json"))]
    done = [p for p in processes if "error" not in p]
    arm: dict[str, Any] = {"mode": mode, "precision": precision, "processes": processes,
                           "complete": bool(processes) and len(done) == len(processes)}
    if done:
        arm["measured"] = {**_totals(done), "members": sum(p["members"] for p in done),
                           "steps_per_member": sorted({p["steps_per_member"] for p in done})}
        arm["projected"] = {**_totals(project(p, target_steps) for p in done), "steps_per_member": target_steps}
    return arm


def ratios(arms: dict[str, dict]) -> dict[str, dict[str, float]]:
    """Packed over serial at each precision and each precision over fp32 in each mode, for the complete
    arms: the member env-steps/s of one over the other's, measured and projected."""
    out = {}
    pairs = [(f"packed_{p}", f"serial_{p}") for p in {a["precision"] for a in arms.values()}]
    pairs += [(f"{m}_{p}", f"{m}_highest") for m in ("packed", "serial") for p in ("tf32", "bf16")]
    for a, b in pairs:
        if arms.get(a, {}).get("complete") and arms.get(b, {}).get("complete"):
            out[f"{a}/{b}"] = {k: arms[a][k]["member_env_steps_per_s"] / arms[b][k]["member_env_steps_per_s"]
                               for k in ("measured", "projected")}
    return dict(sorted(out.items()))


def updates(path: pathlib.Path) -> Optional[dict[str, Any]]:
    """The update-alone rows of an update_profile JSON: µs per update of all members and member-updates
    per second, by precision and members (None without the file)."""
    doc = read_json(path)
    if doc is None:
        return None
    rows = [{k: r.get(k) for k in ("algo", "precision", "members", "us_per_update", "dot_rel_err", "compile_s",
                                    "error")} for r in doc.get("rows", [])]
    for r in rows:
        r["member_updates_per_s"] = r["members"] * 1e6 / r["us_per_update"] if r.get("us_per_update") else None
    return {"file": path.name, "device_kind": doc.get("device_kind"), "rows": rows, "skipped": doc.get("skipped", [])}


def summarize(runs: pathlib.Path, target_steps: int = TARGET_STEPS,
              updates_file: Optional[pathlib.Path] = None) -> dict[str, Any]:
    """The JSON of the whole job (the module docstring says what is in it)."""
    arms = {d.name: summarize_arm(d, target_steps) for d in sorted(runs.iterdir())
            if d.is_dir() and list(d.glob("*.run.json"))}
    budgets = sorted({s for a in arms.values() for s in a.get("measured", {}).get("steps_per_member", [])})
    card = runs / "card.txt"
    out = {"doc": __doc__.split("\n\n")[0].replace("\n", " "), "card": card.read_text().strip() if card.exists() else None,
           "target_steps": target_steps, "budget_steps_per_member": budgets,
           "skipped": [json.loads(line) for line in (runs / "skipped.jsonl").read_text().splitlines()]
           if (runs / "skipped.jsonl").exists() else [],
           "arms": arms, "ratios": ratios(arms)}
    if updates_file is not None:
        out["updates"] = updates(updates_file)
    if any(b < target_steps for b in budgets):
        out["note"] = (f"the runs stopped at {', '.join(f'{b:,}' for b in budgets)} env steps per member, short of "
                       f"{target_steps:,}: 'measured' is their whole wall, 'projected' the same start-up and "
                       f"compile with the steady training rate and one evaluation per --eval-every steps up to "
                       f"{target_steps:,}")
    return out


def _num(value: Optional[float], digits: int = 0) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:,.{digits}f}"


PRECISION_ORDER = {"highest": 0, "high": 1, "default": 2, "tf32": 3, "bf16": 4}


def _update_rows(updates: dict[str, Any]) -> list[str]:
    """Update-alone rows: µs per update of all members, member-updates/s, and the speed-up over fp32."""
    fp32 = {r["members"]: r["us_per_update"] for r in updates["rows"]
            if r.get("precision") == "highest" and r.get("us_per_update")}
    lines = ["| members | precision | µs per update | member-updates/s | vs fp32 |", "|---|---|---|---|---|"]
    for r in sorted(updates["rows"], key=lambda r: (r["members"], PRECISION_ORDER.get(r.get("precision"), 9))):
        if not r.get("us_per_update"):
            lines.append(f"| {r['members']} | {r.get('precision')} | {r.get('error', 'no figure')} | | |")
            continue
        base = fp32.get(r["members"])
        lines.append(f"| {r['members']} | {r['precision']} | {_num(r['us_per_update'], 1)} | "
                     f"{_num(r['member_updates_per_s'])} | {_num(base / r['us_per_update'], 2) + 'x' if base else '–'} |")
    if updates.get("skipped"):
        sizes = sorted({r["members"] for r in updates["skipped"]})
        lines.append(f"\nLeft out by the time budget: {', '.join(map(str, sizes))} members.")
    return lines


def table(doc: dict[str, Any]) -> str:
    """The Markdown of a `summarize` JSON: the update alone, each arm's whole wall and its projection,
    the ratios, and what was skipped or cut short."""
    target = doc["target_steps"]
    lines = [f"# Throughput on {doc.get('card') or 'an unnamed card'}\n"]
    if doc.get("updates"):
        lines += [f"## The update alone (OPAC², {doc['updates'].get('device_kind')})\n", *_update_rows(doc["updates"]), ""]
    lines += ["## The tasks, one after another (serial) and in one program (packed)\n",
              "Member env-steps/s = members x env steps per member / the processes' whole wall (start-up, "
              f"compile, training, evaluation). Projected: the same start-up and compile, the steady training "
              f"rate and the measured cost per evaluation, at {target:,} steps per member.\n",
              "| arm | members | steps per member | wall s | compile s | train s | eval s | other s | "
              f"member env-steps/s | at {target:,}: wall s | at {target:,}: member env-steps/s |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, arm in doc["arms"].items():
        m, pr = arm.get("measured"), arm.get("projected")
        if m is None:
            errors = "; ".join(f"{p['label']}: {p.get('error')}" for p in arm["processes"])
            lines.append(f"| {name} | | | | | | | | no process finished ({errors}) | | |")
            continue
        flag = "" if arm["complete"] else " (incomplete)"
        lines.append(f"| {name}{flag} | {m['members']} | {', '.join(f'{s:,}' for s in m['steps_per_member'])} | "
                     f"{_num(m['wall_s'])} | {_num(m['compile_s'])} | {_num(m['train_s'])} | {_num(m['eval_s'])} | "
                     f"{_num(m['other_s'])} | {_num(m['member_env_steps_per_s'])} | {_num(pr['wall_s'])} | "
                     f"{_num(pr['member_env_steps_per_s'])} |")
    if doc["ratios"]:
        lines += ["", "| ratio of member env-steps/s | measured | projected |", "|---|---|---|"]
        lines += [f"| {k} | {_num(v['measured'], 2)} | {_num(v['projected'], 2)} |" for k, v in doc["ratios"].items()]
    notes = [doc["note"]] if doc.get("note") else []
    notes += [f"{p['label']} of {name} stopped at the deadline, at {p['steps_per_member']:,} steps per member"
              for name, arm in doc["arms"].items() for p in arm["processes"] if p.get("cut_short")]
    notes += [f"{s['arm']} {s['label']}: not started, {s['left_s']} s of the job left" for s in doc.get("skipped", [])]
    if notes:
        lines += ["", *[f"- {n}" for n in notes]]
    return "\n".join(lines) + "\n"


def _print_summary(out: dict[str, Any], target_steps: int) -> None:
    for r in (out.get("updates") or {}).get("rows", []):
        print(f"update alone, {r['members']} members, {r['precision']}: " + (
            f"{r['us_per_update']:.1f} us, {r['member_updates_per_s']:,.0f} member-updates/s"
            if r.get("us_per_update") else str(r.get("error"))))
    for name, arm in out["arms"].items():
        m, pr = arm.get("measured"), arm.get("projected")
        if m is None:
            print(f"{name}: no process finished ({', '.join(p.get('error', '') for p in arm['processes'])})")
            continue
        print(f"{name}: {m['members']} members, {m['wall_s']:.0f} s wall (compile {m['compile_s']:.0f}, train "
              f"{m['train_s']:.0f}, eval {m['eval_s']:.0f}): {m['member_env_steps_per_s']:,.0f} member-env-steps/s; "
              f"at {target_steps:,} steps {pr['member_env_steps_per_s']:,.0f}/s"
              + ("" if arm["complete"] else " (incomplete)"))
    if "note" in out:
        print(out["note"])


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.trainer.throughput_summary", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="the run folders of the job into its JSON")
    c.add_argument("runs", type=pathlib.Path, help="the folder of arms (runs/throughput)")
    c.add_argument("--out", type=pathlib.Path, required=True, help="the JSON file to write")
    c.add_argument("--target-steps", type=int, default=TARGET_STEPS, help="env steps per member to project to")
    c.add_argument("--updates", type=pathlib.Path, default=None, help="update_profile JSON of the same job")
    t = sub.add_parser("table", help="the job's JSON into Markdown tables")
    t.add_argument("json", type=pathlib.Path, help="the JSON that collect wrote")
    t.add_argument("--out", type=pathlib.Path, required=True, help="the Markdown file to write")
    a = p.parse_args(argv)
    if a.command == "table":
        doc = read_json(a.json)
        if doc is None or "arms" not in doc:
            print(f"error: {a.json}: not a JSON of throughput_summary collect", file=sys.stderr)
            return 2
        a.out.write_text(table(doc))
        print(a.out)
        return 0
    if not a.runs.is_dir():
        print(f"error: {a.runs}: no such folder", file=sys.stderr)
        return 2
    out = summarize(a.runs, a.target_steps, a.updates)
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    _print_summary(out, a.target_steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
