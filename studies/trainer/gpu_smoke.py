"""The GPU smoke job: the runs a GPU user starts, with the host's defaults, each for a short budget,
so that a long run never meets a start-up failure that a few minutes would have shown.

    python -m studies.trainer.gpu_smoke --out $OUT/gpu_smoke.json [--steps 20000] [--deadline 420]

Four rows, one train.py process each (rows 1-3 side by side, since their compiles are CPU work
that the host's cores do in parallel; row 4 after row 1 has compiled, so it loads row 1's programs
from the compilation cache):
1. `readme`: the README's command (`--algo opac2 --env PointPush2 --num-seeds 5`) for --steps;
2. `packed`: two tasks in one program (`--env PointGoal2,PointPush2 --num-seeds 5`);
3. `tf32`: the README's command at `--matmul-precision tf32` (`--precision`: another, e.g. on a CPU);
4. `resume`: the README's command with a checkpoint every quarter of the steps, killed (SIGKILL) once
   the first is complete, then `--resume`d to the end.
No row passes --physics or --eval-mode: each takes the defaults of the host (`auto`). A row passes
when its processes exit 0, its timing.json reached the steps, and every task folder's last
evaluation is at the last step with a finite reward. Each row records the engine and eval mode the
run took (config.json, timing.json), its compile seconds and its env-steps/s per member. The JSON
says `passed` for the whole job; the exit code is 1 if any row failed. `--passed-marker FILE`
writes the commit and card there when every row passed (the launchers read it).
`--base` replaces the README's flags (the tests run the job's logic on the toy env).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import signal
import sys
import time
from typing import Any, Optional

from studies.trainer.train_proc import ROOT, Proc, card, last_eval, read_json, this_commit

README = ["--algo", "opac2", "--env", "PointPush2", "--num-seeds", "5"]
PACKED_ENVS = "PointGoal2,PointPush2"


def _task_dirs(out: pathlib.Path) -> list[pathlib.Path]:
    """The run folders of one process: itself, or each task's folder of a packed program."""
    program = read_json(out / "program.json")
    if program is None:
        return [out]
    return [out / t["dir"] if not pathlib.Path(t["dir"]).is_absolute() else pathlib.Path(t["dir"])
            for t in program.get("tasks", [])]


def first_checkpoint(out: pathlib.Path, before: int) -> Optional[int]:
    """The step of the earliest checkpoint before step `before` whose write has completed (orbax's
    commit marker is there), or None."""
    done = [int(p.name) for p in (out / "checkpoints").glob("*") if p.name.isdigit()
            and int(p.name) < before and (p / "commit_success.txt").exists()]
    return min(done) if done else None


def row_report(name: str, procs: list[Proc], steps: int, note: str = "") -> dict[str, Any]:
    """pass/fail and the figures of a row from its last process's folders (the processes before the
    last are the ones killed on purpose: SIGKILL's exit code is theirs)."""
    last = procs[-1]
    rcs = [p.poll() for p in procs]
    expected = [-signal.SIGKILL] * (len(procs) - 1) + [0]
    timing = read_json(last.out / "timing.json") or {}
    dirs = _task_dirs(last.out)
    configs = [read_json(d / "config.json") or {} for d in dirs]
    evals = [last_eval(d) for d in dirs]
    problems = []
    if rcs != expected:
        problems.append(f"exit codes {rcs} (expected {expected})")
    if timing.get("steps", 0) < steps:
        problems.append(f"reached {timing.get('steps', 0)} of {steps} steps")
    for d, ev in zip(dirs, evals):
        if ev is None or ev.get("step", 0) < steps or not math.isfinite(float(ev.get("eval/reward", math.nan))):
            problems.append(f"{d.name}: no finite evaluation at step {steps}")
    if note:
        problems.insert(0, note)
    return {"row": name, "passed": not problems, "problems": problems,
            "engine": ",".join(sorted({str(c.get("engine")) for c in configs})),
            "eval_mode": timing.get("eval_mode"), "matmul_precision": configs[0].get("matmul_precision") if configs else None,
            "compile_s": timing.get("compile_s"), "env_steps_per_s_per_member": timing.get("env_steps_per_s"),
            "train_s": timing.get("train_s"), "eval_s": timing.get("eval_s"), "steps": timing.get("steps"),
            "members": timing.get("members"), "wall_s": [round(p.wall, 1) if p.wall else None for p in procs],
            "commands": [" ".join(p.args[1:]) for p in procs], "log": str(last.log)}


def smoke(root: pathlib.Path, base: list[str], packed_envs: str, steps: int, deadline_s: float,
          precision: str = "tf32") -> list[dict]:
    """Run the four rows under `root`, stopping whatever is left at the deadline."""
    root.mkdir(parents=True, exist_ok=True)
    end = time.monotonic() + deadline_s
    quarter = max(1, steps // 4)  # checkpoints at the first chunk end past each quarter
    plain = [*base, "--total-steps", str(steps)]
    procs = {"readme": [Proc(plain, root / "readme")],
             "packed": [Proc([*_with_env(base, packed_envs), "--total-steps", str(steps)], root / "packed")],
             "tf32": [Proc([*plain, "--matmul-precision", precision], root / "tf32")]}
    resume_out = root / "resume"
    killed_at: Optional[str] = None
    stage = "waiting"  # waiting (for readme's compile) -> first -> resumed
    while time.monotonic() < end:
        if stage == "waiting" and (procs["readme"][0].compiled() or procs["readme"][0].poll() is not None):
            procs["resume"] = [Proc([*plain, "--checkpoint-every", str(quarter)], resume_out)]
            stage = "first"
        elif stage == "first":
            first = procs["resume"][0]
            step = first_checkpoint(resume_out, steps)
            if step is not None and first.poll() is None:
                first.kill()
                killed_at = f"killed after its checkpoint at {step}"
                procs["resume"].append(Proc(["--resume", str(resume_out)], resume_out))
                stage = "resumed"
            elif first.poll() is not None:
                stage = "resumed"  # it ended before it could be killed: the row says so
        if stage == "resumed" and all(p.poll() is not None for ps in procs.values() for p in ps):
            break
        time.sleep(0.2)
    for ps in procs.values():
        for p in ps:
            p.kill()
    rows = [row_report(name, procs[name], steps) for name in ("readme", "packed", "tf32")]
    if "resume" not in procs:
        rows.append({"row": "resume", "passed": False, "problems": ["never started (the deadline came first)"]})
    else:
        ps = procs["resume"]
        note = "" if killed_at and len(ps) == 2 else "the first process was not killed at its checkpoint"
        rows.append({**row_report("resume", ps, steps, note), "kill": killed_at})
    return rows


def _with_env(base: list[str], envs: str) -> list[str]:
    out = list(base)
    if "--env" in out:
        out[out.index("--env") + 1] = envs
    else:
        out += ["--env", envs]
    return out


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=pathlib.Path, required=True, help="the JSON of the rows")
    ap.add_argument("--root", type=pathlib.Path, default=ROOT / "runs" / "gpu_smoke", help="the run folders")
    ap.add_argument("--steps", type=int, default=20_000, help="env steps per member of every run")
    ap.add_argument("--deadline", type=float, default=420.0, help="seconds for the whole job")
    ap.add_argument("--base", default=" ".join(README), help="train.py flags of the README row")
    ap.add_argument("--packed-envs", default=PACKED_ENVS, help="the tasks of the packed row")
    ap.add_argument("--precision", default="tf32", help="the reduced precision row's --matmul-precision")
    ap.add_argument("--passed-marker", type=pathlib.Path, default=None,
                    help="written with the commit and card when every row passed")
    args = ap.parse_args(argv)
    if args.steps < 2:
        ap.error("--steps must be at least 2 (the resume row checkpoints before the end)")
    import shutil

    shutil.rmtree(args.root, ignore_errors=True)
    t0 = time.monotonic()
    rows = smoke(args.root, args.base.split(), args.packed_envs, args.steps, args.deadline, args.precision)
    report = {"passed": all(r["passed"] for r in rows), "commit": this_commit(), "card": card(),
              "date": time.strftime("%Y-%m-%d"), "steps": args.steps, "wall_s": round(time.monotonic() - t0, 1),
              "deadline_s": args.deadline, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    for r in rows:
        figures = "" if "engine" not in r else (
            f" engine {r['engine']}, eval {r['eval_mode']}, compile {r['compile_s'] or 0:.0f} s, "
            f"{r['env_steps_per_s_per_member'] or 0:,.0f} env-steps/s per member")
        print(f"{r['row']:7s} {'pass' if r['passed'] else 'FAIL'}{figures}"
              + ("" if r["passed"] else f"  ({'; '.join(r['problems'])})"))
    print(f"smoke {'passed' if report['passed'] else 'FAILED'} in {report['wall_s']:.0f} s at {report['commit'][:7]} "
          f"on {report['card']}")
    if report["passed"] and args.passed_marker is not None:
        args.passed_marker.parent.mkdir(parents=True, exist_ok=True)
        args.passed_marker.write_text(json.dumps({"commit": report["commit"], "card": report["card"],
                                                  "date": report["date"]}) + "\n")
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
