"""CPU latency of the Point's solver options, as ratios to the first, timed in one process, interleaved.

    python -m studies.reference.contact_latency [--env PointButton2] [--settings 'iterations=2,ls_iterations=4;...']
        [--num-envs 16] [--steps 20] [--rounds 7] [--out results/envs/contact_latency.json]

Each setting gets the benchmark's program (`jit(vmap(step))` inside `lax.scan`, random actions,
`--steps` agent steps per call); after one warm-up call each, the settings are timed in turn for
`--rounds` rounds, so load from other processes on a shared machine falls on all of them alike. The
median call per setting is reported in ms per agent step and as a ratio to the first setting.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import numpy as np

import envs_mjx
from envs_mjx.physics import parse_options

DEFAULT_SETTINGS = ("iterations=2,ls_iterations=4;iterations=4,ls_iterations=8;iterations=8,ls_iterations=8;"
                    "iterations=100,ls_iterations=50;iterations=4,ls_iterations=8,condim=6")


def program(env, num_envs: int, steps: int):
    """The compiled scan of `steps` batched env steps and its start state."""
    def run(state, key):
        acts = jax.random.uniform(key, (steps, num_envs, env.action_size), minval=-1, maxval=1)
        return jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), None), state, acts)[0]

    state = jax.block_until_ready(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs)))
    fn = jax.jit(run).lower(state, jax.random.key(1)).compile()
    return fn, jax.block_until_ready(fn(state, jax.random.key(2)))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="PointButton2")
    p.add_argument("--settings", default=DEFAULT_SETTINGS, help="';'-separated Physics overrides")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    settings = args.settings.split(";")
    progs = []
    for text in settings:
        env = envs_mjx.make(args.env, impl="jax", **parse_options(text))
        t0 = time.perf_counter()
        progs.append(list(program(env, args.num_envs, args.steps)))
        print(f"{text}: {env.physics.label()} compiled in {time.perf_counter() - t0:.1f} s", flush=True)
    times = [[] for _ in settings]
    for r in range(args.rounds):
        for i, (fn, state) in enumerate(progs):
            t0 = time.perf_counter()
            progs[i][1] = jax.block_until_ready(fn(state, jax.random.key(3 + r)))
            times[i].append(time.perf_counter() - t0)
    ms = [1e3 * float(np.median(t)) / args.steps for t in times]
    rows = [{"setting": s, "ms_per_agent_step": round(m, 2), "ratio": round(m / ms[0], 3), "calls_s": t}
            for s, m, t in zip(settings, ms, times)]
    for row in rows:
        print(f"{row['setting']:45s} {row['ms_per_agent_step']:8.2f} ms/agent step  x{row['ratio']:.2f}")
    if args.out:
        info = {"env": args.env, "num_envs": args.num_envs, "steps_per_call": args.steps, "rounds": args.rounds,
                "device": str(jax.devices()[0]), "date": time.strftime("%Y-%m-%d %H:%M"), "rows": rows}
        pathlib.Path(args.out).write_text(json.dumps(info, indent=1) + "\n")


if __name__ == "__main__":
    main()
