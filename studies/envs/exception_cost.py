"""What does the refused-step check (docs/fidelity.md section 12) cost per env step?

    python -m studies.envs.exception_cost [--envs PointGoal2,DoggoGoal2] [--num-envs 32] [--steps 20]
                                          [--repeats 7] [--impl jax] [--out results/envs/exception_cost_cpu.json]

Both programs run in this process on the same states and actions: the env's step, and the same step
with the check compiled out (`navigation.refused` a constant False and the state choice dropped, so
XLA folds the rest away: the step as it was before the check). Each repeat times one jitted scan of
`steps` vmapped steps of each, alternating, so that a shared machine's load falls on both alike.
`--impl auto` measures under the host's default engine (MuJoCo Warp on a CUDA GPU where warp-lang
imports): the check belongs to the env, not to the engine, so the same patch removes it under both.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from envs_mjx import navigation
from envs_mjx.physics import resolve_impl


def _rollout(env, steps: int):
    """jit(scan of `steps` vmapped env steps from given states and actions)."""
    def run(states, actions):
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.reward
        return jax.lax.scan(body, states, actions)
    return jax.jit(run)


def _programs(name: str, num_envs: int, steps: int, impl: str) -> tuple:
    """(states, actions, checked rollout, unchecked rollout), both compiled."""
    env = envs_mjx.make(name, nworld=num_envs, impl=impl)  # Warp sizes its contact pool for num_envs
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, num_envs, env.action_size), jnp.float32, -1, 1)
    checked = _rollout(env, steps).lower(states, actions).compile()
    with mock.patch.object(navigation, "refused", lambda *a: jnp.bool_(False)), \
            mock.patch.object(navigation, "select", lambda mask, new, old: old):
        unchecked = _rollout(env, steps).lower(states, actions).compile()
    return states, actions, checked, unchecked


def measure(name: str, num_envs: int, steps: int, repeats: int, impl: str = "jax") -> dict:
    """Median and all times (ms per vmapped step) of both programs, and the check's share."""
    states, actions, checked, unchecked = _programs(name, num_envs, steps, impl)
    for prog in (checked, unchecked):  # warm-up
        jax.block_until_ready(prog(states, actions))
    times: dict[str, list[float]] = {"checked": [], "unchecked": []}
    for _ in range(repeats):
        for label, prog in (("checked", checked), ("unchecked", unchecked)):
            t = time.perf_counter()
            jax.block_until_ready(prog(states, actions))
            times[label].append((time.perf_counter() - t) * 1e3 / steps)
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {"env": name, "impl": impl, "num_envs": num_envs, "steps": steps, "repeats": repeats,
            "ms_per_step": med, "all_ms_per_step": times,
            "overhead_frac": med["checked"] / med["unchecked"] - 1.0}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default="PointGoal2,DoggoGoal2")
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--impl", default="jax", help="physics engine: jax, warp or auto (the host's default)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    out = {"backend": jax.default_backend(), "device": str(jax.devices()[0]), "cpu": platform.processor() or
           platform.machine(), "jax": jax.__version__, "rows": []}
    for name in args.envs.split(","):
        r = measure(name, args.num_envs, args.steps, args.repeats, resolve_impl(args.impl))
        out["rows"].append(r)
        print(f"{name} ({r['impl']}): {r['ms_per_step']['checked']:.3f} ms/step checked, {r['ms_per_step']['unchecked']:.3f} "
              f"unchecked ({100 * r['overhead_frac']:+.2f} %)", flush=True)
        if args.out:  # after every env, so a job's time limit keeps the rows it finished
            with open(args.out, "w") as f:
                json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
