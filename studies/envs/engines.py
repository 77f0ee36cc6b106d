"""Agent-steps/s of each physics engine on the same scenes, with MuJoCo C on every CPU core as the baseline.

    python -m studies.envs.engines [--envs PointGoal2,...] [--impls jax,warp] [--presets default,faithful]
                                   [--sizes 80,1024,8192] [--steps 100] [--c-threads 16] [--budget-s 500]
                                   [--out results/envs/engines_gpu.json]

One agent step is the whole control period (all substeps and SG's final forward) under random
actions: jit(vmap(env.step)) inside lax.scan, `--steps` agent steps per call, one warm-up call,
then the median of `--repeats` timed calls. The baseline is `mujoco.rollout` stepping the same
compiled scene with `--c-threads` threads (open-loop random controls, gremlins held still), counted
in agent steps (physics steps / substeps). Every row also has the compile time, the device's peak
memory and whether any world overflowed the Warp engine's buffers. Rows are written as they finish,
and sizes left when `--budget-s` runs out are skipped and listed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import envs_mjx


def bench_env(env, num_envs: int, steps: int, repeats: int) -> dict:
    """Timed calls of `steps` vmapped agent steps of `num_envs` worlds."""

    def run(state, key):
        acts = jax.random.uniform(key, (steps, num_envs, env.action_size), minval=-1, maxval=1)

        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.metrics["physics_overflow"].max()

        state, overflow = jax.lax.scan(body, state, acts)
        return state, overflow.max()

    state = jax.block_until_ready(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs)))
    t0 = time.perf_counter()
    fn = jax.jit(run).lower(state, jax.random.key(1)).compile()
    compile_s = time.perf_counter() - t0
    state, overflow = jax.block_until_ready(fn(state, jax.random.key(2)))  # warm-up
    times, overflows = [], [float(overflow)]
    for r in range(repeats):
        t0 = time.perf_counter()
        state, overflow = jax.block_until_ready(fn(state, jax.random.key(3 + r)))
        times.append(time.perf_counter() - t0)
        overflows.append(float(overflow))
    dt = float(np.median(times))
    stats = jax.devices()[0].memory_stats() or {}
    return {"num_envs": num_envs, "compile_s": compile_s, "agent_steps_per_s": num_envs * steps / dt,
            "ms_per_agent_step": 1e3 * dt / steps, "call_s": times, "overflow": max(overflows) > 0,
            "peak_bytes": stats.get("peak_bytes_in_use"), "finite": bool(jnp.isfinite(state.obs).all())}


def bench_c(env, threads: int, agent_steps: int, batch: int) -> dict:
    """`mujoco.rollout` of `batch` worlds on `threads` threads: agent-steps/s of the same scene."""
    from mujoco import rollout

    m = env.mj_model
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    init = np.empty((batch, mujoco.mj_stateSize(m, spec)))
    for i in range(batch):
        d.qpos[:] = np.asarray(states.data.qpos[i])
        d.mocap_pos[:] = np.asarray(states.data.mocap_pos[i])
        d.mocap_quat[:] = np.asarray(states.data.mocap_quat[i])
        mujoco.mj_getState(m, d, init[i], spec)
    n = env.physics.substeps * agent_steps
    ctrl = np.repeat(np.random.default_rng(0).uniform(-1, 1, (batch, agent_steps, m.nu)), env.physics.substeps, 1)
    datas = [mujoco.MjData(m) for _ in range(threads)]
    rollout.rollout(m, datas, init, ctrl[:, :10])  # warm-up (thread pool, allocation)
    t0 = time.perf_counter()
    rollout.rollout(m, datas, init, ctrl, nstep=n)
    dt = time.perf_counter() - t0
    return {"threads": threads, "batch": batch, "agent_steps_per_s": batch * agent_steps / dt}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(envs_mjx.ENV_NAMES), help="comma list of env names")
    p.add_argument("--impls", default="jax,warp", help="comma list of engines: jax, warp")
    p.add_argument("--presets", default="default", help="comma list of scenes: default, faithful")
    p.add_argument("--sizes", default="80,1024,8192", help="comma list of worlds per call")
    p.add_argument("--steps", type=int, default=100, help="agent steps per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per size (median reported)")
    p.add_argument("--physics", default="", help="Physics overrides, 'key=value,key=value'")
    p.add_argument("--c-threads", type=int, default=os.cpu_count(), help="MuJoCo C threads (0: no baseline)")
    p.add_argument("--c-steps", type=int, default=50, help="agent steps per world of the C baseline")
    p.add_argument("--c-batch", type=int, default=256, help="worlds of the C baseline")
    p.add_argument("--budget-s", type=float, default=float("inf"), help="skip what would start after this")
    p.add_argument("--out", default=None, help="write the JSON here")
    args = p.parse_args()
    t_start = time.perf_counter()
    overrides = envs_mjx.physics.parse_options(args.physics)
    dev = jax.devices()[0]
    out = {"command": "python -m studies.envs.engines " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v not in (None, "")),
        "device": str(dev), "device_kind": getattr(dev, "device_kind", ""), "jax": jax.__version__,
        "mujoco": mujoco.__version__, "host": platform.node(), "cpu_count": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d %H:%M"), "rows": [], "skipped": []}

    def save():
        if args.out:
            with open(args.out, "w") as f:
                json.dump(out, f, indent=1)

    for name in args.envs.split(","):
        for preset in args.presets.split(","):
            base = envs_mjx.make(name, preset=preset, impl=args.impls.split(",")[-1], **overrides)
            if args.c_threads > 0:
                c = bench_c(base, args.c_threads, args.c_steps, args.c_batch)
                out["rows"].append({"env": name, "preset": preset, "impl": "c", **c})
                print(f"{name} {preset}: MuJoCo C {args.c_threads} threads {c['agent_steps_per_s']:.0f} agent-steps/s",
                      flush=True)
                save()
            for impl in args.impls.split(","):
                for n in (int(s) for s in args.sizes.split(",")):
                    if time.perf_counter() - t_start > args.budget_s:
                        out["skipped"].append(f"{name} {preset} {impl} {n}")
                        continue
                    env = envs_mjx.make(name, preset=preset, impl=impl, nworld=n, **overrides)
                    r = bench_env(env, n, args.steps, args.repeats)
                    out["rows"].append({"env": name, "preset": preset, "impl": impl, "physics": env.physics.label(), **r})
                    print(f"  {name} {preset} {impl:4s} n={n:5d} {r['agent_steps_per_s']:10.0f} agent-steps/s "
                          f"{r['ms_per_agent_step']:8.2f} ms/step compile {r['compile_s']:.0f}s "
                          f"overflow={r['overflow']} finite={r['finite']} peak={r['peak_bytes']}", flush=True)
                    save()
    save()


if __name__ == "__main__":
    main()
