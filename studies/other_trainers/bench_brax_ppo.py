"""Env-steps/s of one task stepped alone, behind the Playground adapter, through Playground's Brax
wrapper, and inside Brax PPO's training loop, all in one process on one device.

    python studies/other_trainers/bench_brax_ppo.py --num-envs 2048 --out results/other_trainers/brax_ppo_PointGoal2_h100.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from importlib import metadata
from typing import Callable

import jax

import envs_mjx
from envs_mjx.playground import PlaygroundEnv


def _rollout_rate(reset: Callable, step: Callable, num_envs: int, action_size: int, steps: int,
                  repeats: int) -> dict:
    """Env-steps/s of `steps` batched steps under one jit (uniform random actions), best of `repeats`."""

    @jax.jit
    def rollout(state, key):
        def body(s, k):
            return step(s, jax.random.uniform(k, (num_envs, action_size), minval=-1.0)), None
        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    state = jax.jit(reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))
    t0 = time.perf_counter()
    state = jax.block_until_ready(rollout(state, jax.random.PRNGKey(1)))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(rollout(state, jax.random.PRNGKey(2 + r)))
        best = min(best, time.perf_counter() - t0)
    return {"env_steps_per_s": num_envs * steps / best, "seconds": best, "first_call_s": compile_s}


def _ppo_rate(env: PlaygroundEnv, args: argparse.Namespace) -> dict:
    """Brax PPO's own `training/sps` of its last training epoch (the first one includes compiling)."""
    from brax.training.agents.ppo import train as ppo
    from mujoco_playground import wrapper

    per_step = args.ppo_batch_size * args.ppo_minibatches * args.ppo_unroll
    records = []
    ppo.train(env, num_timesteps=per_step * args.ppo_steps_per_epoch * 2, episode_length=1000,
              wrap_env_fn=wrapper.wrap_for_brax_training, num_envs=args.num_envs,
              unroll_length=args.ppo_unroll, batch_size=args.ppo_batch_size,
              num_minibatches=args.ppo_minibatches, num_updates_per_batch=1, num_evals=3,
              num_eval_envs=args.ppo_eval_envs, progress_fn=lambda step, m: records.append((step, dict(m))),
              seed=0)
    step, last = records[-1]
    return {"env_steps_per_s": float(last["training/sps"]), "env_steps": int(step),
            "eval_episode_cost": float(last["eval/episode_cost"]),
            "eval_episode_reward": float(last["eval/episode_reward"])}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="PointGoal2", choices=envs_mjx.ENV_NAMES)
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--steps", type=int, default=200, help="steps per timed rollout")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--ppo-unroll", type=int, default=20)
    p.add_argument("--ppo-batch-size", type=int, default=256)
    p.add_argument("--ppo-minibatches", type=int, default=8)
    p.add_argument("--ppo-steps-per-epoch", type=int, default=10, help="PPO training steps per timed epoch")
    p.add_argument("--ppo-eval-envs", type=int, default=128)
    p.add_argument("--out", type=pathlib.Path, required=True)
    args = p.parse_args(argv)
    for name in ("num_envs", "steps", "repeats", "ppo_unroll", "ppo_batch_size", "ppo_minibatches",
                 "ppo_steps_per_epoch", "ppo_eval_envs"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    if (args.ppo_batch_size * args.ppo_minibatches) % args.num_envs:
        p.error("--ppo-batch-size x --ppo-minibatches must be a multiple of --num-envs (Brax PPO)")
    if args.out.exists():
        p.error(f"{args.out} exists")
    from mujoco_playground import wrapper

    inner = envs_mjx.make(args.env)
    adapter = PlaygroundEnv(inner)
    wrapped = wrapper.wrap_for_brax_training(adapter, episode_length=1000, action_repeat=1)
    shape = (args.num_envs, inner.action_size, args.steps, args.repeats)
    rows = {
        "env_alone": _rollout_rate(jax.vmap(inner.reset), jax.vmap(inner.step), *shape),
        "adapter": _rollout_rate(jax.vmap(adapter.reset), jax.vmap(adapter.step), *shape),
        "adapter_in_playground_wrapper": _rollout_rate(wrapped.reset, wrapped.step, *shape),
        "brax_ppo_training": _ppo_rate(adapter, args),
    }
    alone = rows["env_alone"]["env_steps_per_s"]
    for row in rows.values():
        row["relative_to_env_alone"] = row["env_steps_per_s"] / alone
    record = {
        "env": args.env, "num_envs": args.num_envs, "steps": args.steps, "repeats": args.repeats,
        "ppo": {k[4:]: v for k, v in vars(args).items() if k.startswith("ppo_")},
        "device": str(jax.devices()[0].device_kind), "platform": jax.default_backend(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "versions": {pkg: metadata.version(pkg) for pkg in ("jax", "mujoco", "mujoco-mjx", "brax", "playground")},
        "command": " ".join([pathlib.Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")
    for name, row in rows.items():
        print(f"{name:32s} {row['env_steps_per_s']:12,.0f} env-steps/s  x{row['relative_to_env_alone']:.3f}")


if __name__ == "__main__":
    main()
