"""Safety-Gymnasium's own vector env stepped with random actions: the baseline of `gym_benchmark`.

    .venv-sgn/bin/python studies/envs/sgn_vector_bench.py --env SafetyPointGoal2-v0 --num-envs 16 --steps 50

Runs under the Safety-Gymnasium 1.0.0 venv (Python 3.10, no JAX; /work/shared/docs/reference_oracle.md
tells how to make it) and prints one JSON object: agent-steps/s of `SafetySyncVectorEnv` (one
process) and of `SafetyAsyncVectorEnv` (one worker process per env), each timed over `--steps`
steps after `--warmup` steps, and the seconds their construction took.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def bench(env_id: str, num_envs: int, steps: int, warmup: int, asynchronous: bool) -> dict:
    import safety_gymnasium

    t0 = time.perf_counter()
    envs = safety_gymnasium.vector.make(env_id, num_envs=num_envs, asynchronous=asynchronous)
    envs.reset(seed=0)
    start_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (warmup + steps, *envs.action_space.shape)).astype(np.float32)
    for a in acts[:warmup]:
        envs.step(a)
    t0 = time.perf_counter()
    for a in acts[warmup:]:
        out = envs.step(a)
    dt = time.perf_counter() - t0
    envs.close()
    assert len(out) == 6, "Safety-Gymnasium's step returns six values"
    return {"agent_steps_per_s": num_envs * steps / dt, "start_s": start_s, "processes": num_envs if asynchronous else 1}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="SafetyPointGoal2-v0")
    p.add_argument("--num-envs", type=int, required=True)
    p.add_argument("--steps", type=int, default=50, help="timed vector steps")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--modes", default="sync,async", help="comma list: sync (one process), async (a process per env)")
    a = p.parse_args(argv)
    import safety_gymnasium

    out = {"safety_gymnasium": safety_gymnasium.__version__, "env": a.env, "num_envs": a.num_envs}
    for mode in a.modes.split(","):
        out[mode] = bench(a.env, a.num_envs, a.steps, a.warmup, asynchronous=mode == "async")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
