"""Agent-steps/s of the MJX envs against num_envs, with compile times and a MuJoCo C baseline.

    python -m studies.envs.benchmark [--envs PointGoal2,...] [--sizes 1,16,64] [--preset default,fast]
                                 [--physics iterations=4,...] [--steps 20] [--out b.json]

One agent step = the full 0.02 s control period (all substeps + the final forward), random actions,
jit(vmap(step)) inside lax.scan (`--steps` agent steps per call; one warm-up call, then the median
of `--repeats` timed calls). The baseline steps the same scene in MuJoCo C, one process, through
the same SG step loop, at SG's original settings (`Physics.faithful()`: the robot's original
split, Newton 100/50, condim 6, all contacts); the C stepping at the preset's own settings is
reported too. `ratio_vs_c_original` = MJX agent-steps/s / C original steps/s, same run.
GPU: python -m studies.envs.benchmark --sizes 1,16,80,320,1280,8192 --steps 100 --out bench_gpu.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx.physics import Physics, parse_options


def bench_mjx(env, num_envs: int, steps: int, repeats: int) -> dict:
    def run(state, key):
        acts = jax.random.uniform(key, (steps, num_envs, env.action_size), minval=-1, maxval=1)
        return jax.lax.scan(lambda s, a: (jax.vmap(env.step)(s, a), None), state, acts)[0]

    reset = jax.jit(jax.vmap(env.reset))
    state = jax.block_until_ready(reset(jax.random.split(jax.random.key(0), num_envs)))
    t0 = time.perf_counter()
    fn = jax.jit(run).lower(state, jax.random.key(1)).compile()
    compile_s = time.perf_counter() - t0
    state = jax.block_until_ready(fn(state, jax.random.key(2)))  # warm-up
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(fn(state, jax.random.key(3 + r)))
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    return {"num_envs": num_envs, "compile_s": compile_s, "agent_steps_per_s": num_envs * steps / dt,
            "ms_per_agent_step": 1e3 * dt / steps, "call_s": times,
            "finite": bool(jnp.isfinite(state.obs).all())}


def bench_c(env, physics: Physics, steps: int) -> float:
    """MuJoCo C, one process, steps/s of SG's step loop (ctrl, n x mj_step, mj_forward)."""
    from studies.envs.fidelity import CSim

    sim = CSim(env, physics)
    sim.reset(env.sample_layout(jax.random.key(0)))
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, env.action_size))
    for a in acts[:20]:  # warm-up
        sim.step(a)
    t0 = time.perf_counter()
    for a in acts:
        sim.step(a)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(envs_mjx.ENV_NAMES), help="comma list of env names")
    gpu = jax.default_backend() != "cpu"
    p.add_argument("--sizes", default="1,16,80,320,1280,8192" if gpu else "1,16,64", help="comma list of num_envs")
    p.add_argument("--preset", default="default", help="comma list of physics presets: default, fast, faithful")
    p.add_argument("--physics", default="", help="Physics overrides on every preset, 'key=value,key=value'")
    p.add_argument("--steps", type=int, default=100 if gpu else 20, help="agent steps per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per size (median reported)")
    p.add_argument("--c-steps", type=int, default=500, help="MuJoCo C baseline steps")
    p.add_argument("--out", default=None, help="write the JSON here")
    args = p.parse_args()
    overrides = parse_options(args.physics)
    dev = jax.devices()[0]
    results = {"command": "python -m studies.envs.benchmark " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v not in (None, "")),
        "device": str(dev), "device_kind": getattr(dev, "device_kind", ""), "backend": jax.default_backend(),
        "jax": jax.__version__, "host": platform.node(), "cpu_count": __import__("os").cpu_count(),
        "date": time.strftime("%Y-%m-%d %H:%M"), "steps_per_call": args.steps, "runs": []}
    rows = []
    for name in args.envs.split(","):
        base = envs_mjx.make(name)
        c_orig = bench_c(base, Physics.faithful(), args.c_steps)
        print(f"{name}: MuJoCo C one process, original settings {c_orig:.0f} steps/s", flush=True)
        for preset in args.preset.split(","):
            env = envs_mjx.make(name, preset=preset, **overrides)
            c_same = bench_c(env, env.physics, args.c_steps)
            run = {"env": name, "preset": preset, "physics": env.physics.label(),
                   "physics_fields": {k: v for k, v in env.physics.__dict__.items()},
                   "c_original_steps_per_s": c_orig, "c_same_settings_steps_per_s": c_same, "mjx": []}
            print(f"  {name} [{preset}: {env.physics.label()}] MuJoCo C same settings {c_same:.0f} steps/s",
                  flush=True)
            for n in (int(s) for s in args.sizes.split(",")):
                r = bench_mjx(env, n, args.steps, args.repeats)
                r["ratio_vs_c_original"] = r["agent_steps_per_s"] / c_orig
                run["mjx"].append(r)
                rows.append((name, preset, n, r["agent_steps_per_s"], r["ms_per_agent_step"], r["compile_s"],
                             r["ratio_vs_c_original"]))
                print(f"    num_envs={n:6d} {r['agent_steps_per_s']:10.0f} agent-steps/s "
                      f"{r['ms_per_agent_step']:8.2f} ms/step compile {r['compile_s']:.1f}s "
                      f"x{r['ratio_vs_c_original']:.2f} vs C original finite={r['finite']}", flush=True)
                if args.out:  # after every size, so a run cut off by its time limit keeps what it measured
                    with open(args.out, "w") as f:
                        json.dump({**results, "runs": results["runs"] + [run]}, f, indent=1)
            results["runs"].append(run)
    print(f"\n{results['device']} ({results['device_kind']}), {args.steps} agent steps per call")
    print(f"{'env':14s} {'preset':8s} {'envs':>6s} {'agent-steps/s':>14s} {'ms/step':>9s} {'compile s':>9s} "
          f"{'vs C orig':>9s}")
    for name, preset, n, sps, ms, comp, ratio in rows:
        print(f"{name:14s} {preset:8s} {n:6d} {sps:14.0f} {ms:9.2f} {comp:9.1f} {ratio:9.2f}")


if __name__ == "__main__":
    main()
