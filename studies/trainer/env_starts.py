"""Does every env start, train and evaluate under one engine and evaluation mode? (A script, not a test.)

    python -m studies.trainer.env_starts --physics impl=warp --eval-mode lanes --out env_starts.json

One train.py process per env, one after another: OPAC², one member, 2 envs, 200 env steps (updates
from step 100), then one whole evaluation episode: the sizes of the CPU tests of the GPU's
defaults (tests/train/test_gpu_defaults.py), which CI runs on PointGoal2 and CarGoal2 only. A row
passes when the process exits 0, the run reached its steps, recorded the engine and evaluation
mode asked for (whatever `auto` took, otherwise), and evaluated at the last step with a finite
reward and a positive length. On the 2-core CPU each env takes about 4 minutes under Warp; before
a GPU runs long jobs on envs no test starts, the same command there costs their compiles.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import time
from typing import Any, Optional

from studies.trainer.train_proc import ROOT, Proc, card, last_eval, read_json, this_commit

SIZES = ["--algo", "opac2", "--num-seeds", "1", "--num-envs", "2", "--chunk-steps", "100", "--initial-steps", "100",
         "--update-after", "100", "--batch-size", "32", "--buffer-size", "1000", "--val-buffer-size", "100",
         "--total-steps", "200", "--eval-every", "100000", "--eval-episodes", "1", "--checkpoint-every", "0"]
STEPS = 200


def row(env: str, proc: Proc, physics: Optional[str], eval_mode: Optional[str]) -> dict[str, Any]:
    """One env's outcome, read from its run folder."""
    config = read_json(proc.out / "config.json") or {}
    timing = read_json(proc.out / "timing.json") or {}
    ev = last_eval(proc.out) or {}
    impl = physics.split("impl=", 1)[1].split(",")[0] if physics and "impl=" in physics else None
    out = {"env": env, "rc": proc.poll(), "engine": config.get("engine"), "eval_mode": timing.get("eval_mode"),
           "steps": timing.get("steps"), "eval_step": ev.get("step"), "eval_length": ev.get("eval/length"),
           "eval_reward": ev.get("eval/reward"), "wall_s": round(proc.wall, 1) if proc.wall else None,
           "command": " ".join(proc.args[1:])}
    reward = out["eval_reward"]
    out["passed"] = bool(
        out["rc"] == 0 and out["steps"] == STEPS and out["eval_step"] == STEPS
        and isinstance(reward, (int, float)) and math.isfinite(reward) and (out["eval_length"] or 0) > 0
        and (impl in (None, "auto") or out["engine"] == impl)
        and (eval_mode in (None, "auto") or out["eval_mode"] == eval_mode))
    return out


def main(argv: Optional[list[str]] = None) -> int:
    import envs_mjx

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--envs", default=",".join(envs_mjx.ENV_NAMES), help="comma list (default: the nine)")
    ap.add_argument("--physics", default=None, help="train.py's --physics (default: the host's auto)")
    ap.add_argument("--eval-mode", default=None, help="train.py's --eval-mode (default: the host's auto)")
    ap.add_argument("--root", type=pathlib.Path, default=ROOT / "runs" / "env_starts", help="the run folders")
    ap.add_argument("--out", type=pathlib.Path, required=True, help="the JSON of the rows")
    a = ap.parse_args(argv)
    extra = ([f"--physics={a.physics}"] if a.physics else []) + ([f"--eval-mode={a.eval_mode}"] if a.eval_mode else [])
    a.root.mkdir(parents=True, exist_ok=True)
    rows = []
    for env in a.envs.split(","):
        proc = Proc([*SIZES, "--env", env, *extra, "--overwrite"], a.root / env)
        while proc.poll() is None:
            time.sleep(1.0)
        rows.append(row(env, proc, a.physics, a.eval_mode))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "command"}), flush=True)
        a.out.write_text(json.dumps({"commit": this_commit(), "card": card(), "physics": a.physics,
                                     "eval_mode": a.eval_mode, "rows": rows}, indent=2))
    passed = all(r["passed"] for r in rows)
    print(f"{sum(r['passed'] for r in rows)} of {len(rows)} envs passed", flush=True)
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
