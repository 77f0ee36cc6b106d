"""train.py's whole loop under each physics engine on one card: what a member's env step costs there
with the updates, the evaluation and the start-up, so every env's 1M and 5M runs are priced from a
measured loop.

    python -m studies.trainer.engine_loop --phase warm|time --runs "PointButton2:jax PointButton2:warp" --out F

Each run is OPAC², 5 seeds x --num-envs envs, --chunks whole chunks of train.py's default chunk
(10,000 env steps rounded down to a multiple of --num-envs), the host's --eval-mode, one evaluation
at the end (--eval-every is the timed run's length in both phases, so both compile the same
programs), no checkpoints. `warm` starts every run side by side for one chunk from the
compilation cache the caller emptied: their cold compiles (side by side, so an upper bound of one
alone) and the cache that `time` loads. `time` runs them one after another and reports, per run:
exit code, engine and eval mode recorded, compile s, train s, eval s (outside the iterations: the
lanes' drain), env-steps/s per member (training, lanes inside), overflow stops, and the projection of
a 1M and a 5M run's wall: start-up + compile + steps / rate + one evaluation per 100k steps at the
lanes' per-step cost (inside the rate) plus the final drain. `overflow` says whether a member was stopped
because Warp's contact pool or constraint rows overflowed (the run then exits non-zero).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import Any, Optional

from studies.trainer.train_proc import Proc, card, read_json, this_commit

DEFAULT_CHUNK = 10_000
SEEDS = 5


def steps_of(num_envs: int, chunks: int) -> int:
    """Env steps per member of `chunks` whole default chunks."""
    return (DEFAULT_CHUNK // num_envs) * num_envs * chunks


def _args(env: str, impl: str, num_envs: int, total: int, eval_every: int) -> list[str]:
    return ["--algo", "opac2", "--env", env, "--num-seeds", str(SEEDS), "--num-envs", str(num_envs),
            "--total-steps", str(total), "--eval-every", str(eval_every), "--checkpoint-every", "0",
            "--physics", f"impl={impl}"]


def report(name: str, proc: Proc, total: int) -> dict[str, Any]:
    """A run's figures from its folder, and its 1M / 5M projection."""
    timing = read_json(proc.out / "timing.json") or {}
    config = read_json(proc.out / "config.json") or {}
    log = proc.log.read_text(errors="replace") if proc.log.exists() else ""
    rate = timing.get("env_steps_per_s") or 0.0
    row: dict[str, Any] = {
        "run": name, "rc": proc.poll(), "engine": config.get("engine"), "eval_mode": timing.get("eval_mode"),
        "steps": timing.get("steps"), "asked_steps": total, "compile_s": timing.get("compile_s"),
        "train_s": timing.get("train_s"), "eval_s": timing.get("eval_s"), "env_steps_per_s_per_member": rate,
        "wall_s": round(proc.wall, 1) if proc.wall else None, "overflow": "buffers overflowed" in log,
        "command": " ".join(proc.args[1:])}
    if rate and proc.wall and timing.get("steps"):
        fixed = proc.wall - (timing.get("train_s") or 0.0) - (timing.get("eval_s") or 0.0)  # start-up + compile
        drain = timing.get("eval_s") or 0.0
        row["projected_wall_s"] = {str(n): round(fixed + n / rate + drain, 1) for n in (1_000_000, 5_000_000)}
        row["projected_wall_note"] = ("start-up and compile as measured, training at the measured rate (the "
                                      "lanes of in-flight evaluations inside it), the final drain as measured")
    return row


def run(phase: str, runs: list[tuple[str, str]], num_envs: int, chunks: int, root: pathlib.Path,
        deadline_s: float) -> list[dict]:
    total = steps_of(num_envs, chunks)
    length = total if phase == "time" else steps_of(num_envs, 1)
    end = time.monotonic() + deadline_s
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    if phase == "warm":
        procs = [(f"{e}:{i}", Proc(_args(e, i, num_envs, length, total), root / f"warm_{e}_{i}")) for e, i in runs]
        while time.monotonic() < end and any(p.poll() is None for _, p in procs):
            time.sleep(1.0)
        for name, p in procs:
            p.kill()
            rows.append(report(name, p, length))
        return rows
    for e, i in runs:
        left = end - time.monotonic()
        if left < 60:
            rows.append({"run": f"{e}:{i}", "skipped": f"{left:.0f} s of the deadline left"})
            continue
        p = Proc(_args(e, i, num_envs, length, total), root / f"time_{e}_{i}", gpu_share=0.6)
        while time.monotonic() < end and p.poll() is None:
            time.sleep(0.5)
        p.kill()
        rows.append(report(f"{e}:{i}", p, length))
        print(json.dumps({k: rows[-1].get(k) for k in ("run", "rc", "engine", "eval_mode", "compile_s", "train_s",
                                                      "eval_s", "env_steps_per_s_per_member", "projected_wall_s")}),
              flush=True)
    return rows


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--phase", choices=("warm", "time"), default="time")
    ap.add_argument("--runs", default="PointButton2:jax PointButton2:warp CarGoal2:warp DoggoGoal2:warp",
                    help="space-separated env:impl pairs")
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--chunks", type=int, default=3)
    ap.add_argument("--root", type=pathlib.Path, default=pathlib.Path("runs/engines"))
    ap.add_argument("--deadline", type=float, default=540.0)
    ap.add_argument("--out", type=pathlib.Path, required=True)
    args = ap.parse_args(argv)
    try:
        runs = [(p.split(":")[0], p.split(":")[1]) for p in args.runs.split()]
    except IndexError:
        ap.error(f"--runs takes env:impl pairs, got {args.runs!r}")
    t0 = time.monotonic()
    rows = run(args.phase, runs, args.num_envs, args.chunks, args.root, args.deadline)
    out = {"phase": args.phase, "commit": this_commit(), "card": card(), "date": time.strftime("%Y-%m-%d"),
           "num_envs": args.num_envs, "members": SEEDS, "steps": steps_of(args.num_envs, args.chunks),
           "wall_s": round(time.monotonic() - t0, 1), "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    ok = all(r.get("rc") == 0 for r in rows)
    print(f"engines {args.phase}: {sum(r.get('rc') == 0 for r in rows)} of {len(rows)} runs exited 0 "
          f"in {out['wall_s']:.0f} s on {out['card']}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
