"""The stability run (64 envs x 10,000 random-action steps) as 640 whole episodes, in blocks.

An episode ends at step 1000 and the batched env then resets every env in full (a new layout and
a new MjData), so an env's steps 1001-2000 are a fresh episode drawn like its first: 64 envs x
10,000 steps are 640 independent 1000-step episodes. Blocks of `--block` envs x 1000 steps, a
seed each, add up to them. Each block's summary is a line of `--out` the moment it ends, and
`python -m studies.envs.stability_collect --blocks` files the lines into the repo's record, which is what says
how many episodes are left: no state file has to outlive the process.

    python -m studies.envs.stability_episodes --record results/envs/stability_gpu.json \\
        --envs DoggoGoal2 CarGoal2 --block 192 --budget-s 520 --out blocks.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import numpy as np

import envs_mjx
from studies.envs.fidelity_robots import PEN_EDGES, fresh_stats, random_action_program, run_chunk, stability_summary

EPISODE = 1000      # agent steps per episode (SG's num_steps)
TARGET = 640        # 64 envs x 10,000 steps
SEED_BASE = 1000    # block k of an env resets from PRNGKey(SEED_BASE + k); the continuous run used 0
# its actions come from key(ACTION_OFFSET + seed), a root no block's reset uses. (The first three
# blocks filed, DoggoGoal2 1000-1001 and DoggoButton2 1000, drew them from seed + 1, the next
# block's reset root; their rows have no "action_seed".)
ACTION_OFFSET = 1_000_000
# rough agent-steps/s at a few hundred envs (H100/H200, docs/performance.md) and compile s, to decide
# whether a first block still fits the budget; later blocks use the measured time of the last one
RATE_GUESS = {"Point": 20_000.0, "Car": 1_000.0, "Doggo": 2_300.0}
COMPILE_GUESS_S = 60.0


def continuous_episodes(row: dict) -> int:
    """Whole episodes in a row of the continuous (state-file) run: batch x completed 1000-step spans."""
    return row["batch"] * (row["steps_done"] // EPISODE)


def blocks_of(record: dict, env: str) -> list[dict]:
    return [b for b in record.get("blocks", []) if b["env"] == env]


def episodes_done(record: dict, env: str) -> int:
    cont = sum(continuous_episodes(r) for r in record.get("runs", []) if r["env"] == env)
    return cont + sum(b["episodes"] for b in blocks_of(record, env))


def run_blocks(name: str, sizes: list[int], seeds: list[int], chunk: int, deadline: float, on_block,
               env=None) -> None:
    """Blocks of `sizes[i]` envs x one episode from `PRNGKey(seeds[i])`, while each is predicted to end
    before `deadline` (time.time()); a new size compiles a new program. `env`: `make(name)` unless given
    (a test passes one with short episodes)."""
    env = env if env is not None else envs_mjx.make(name)
    episode, programs, last_s = env.episode_length, {}, None
    robot = next(r for r in RATE_GUESS if name.startswith(r))
    for size, seed in zip(sizes, seeds):
        guess = last_s if size in programs and last_s is not None else \
            size * episode / RATE_GUESS[robot] + COMPILE_GUESS_S
        if time.time() + guess > deadline:
            print(f"{name}: block of {size} envs (seed {seed}) would end past the budget (~{guess:.0f} s): stopped",
                  flush=True)
            return
        t0, compiles = time.time(), size not in programs
        if compiles:
            programs[size] = random_action_program(env, size, chunk)
        reset, run = programs[size]
        state = reset(jax.random.PRNGKey(seed))
        key, stats, first_s = jax.random.key(ACTION_OFFSET + seed), fresh_stats(), None
        while stats["steps_done"] < episode:
            state, key, stats = run_chunk(run, state, key, stats, chunk, lambda: time.time() - t0)
            first_s = first_s if first_s is not None else round(time.time() - t0, 1)
        n = episode // chunk  # the block's time without a compile in its first chunk
        last_s = (stats["seconds"] - first_s) * n / (n - 1) if compiles and n > 1 else stats["seconds"]
        on_block(stability_summary(name, env.physics.label(), size, episode, stats, {
            "seed": seed, "action_seed": ACTION_OFFSET + seed, "episodes": size, "first_chunk_s_incl_compile": first_s,
            "device": jax.devices()[0].device_kind}))


def plan(record: dict, env: str, block: int, target: int = TARGET) -> tuple[list[int], list[int]]:
    """(block sizes, seeds) that bring `env` to `target` episodes; the last block may be smaller."""
    left = max(0, target - episodes_done(record, env))
    sizes = [block] * (left // block) + ([left % block] if left % block else [])
    first = SEED_BASE + len(blocks_of(record, env))
    return sizes, list(range(first, first + len(sizes)))


def combine(record: dict, env: str) -> dict:
    """One env's totals over the continuous run's rows and the blocks: the issue's figures."""
    rows = [r for r in record.get("runs", []) if r["env"] == env] + blocks_of(record, env)
    if not rows:
        raise ValueError(f"no stability rows for {env}")

    def pick(f, k):
        vals = [r[k] for r in rows if r.get(k) is not None]
        return f(vals) if vals else None

    counted, below = 0, np.zeros(len(PEN_EDGES), int)
    for r in rows:
        if "env_steps_floor_contact_below" not in r:
            continue  # the continuous run's first rows came before the floor statistics
        counted += r["batch"] * (r["steps_done"] - r.get("floor_contact_counted_from_step", 0))
        below += [r["env_steps_floor_contact_below"].get(str(e), 0) for e in PEN_EDGES]
    return {"env": env, "episodes": episodes_done(record, env),
            "env_steps": sum(r["batch"] * r["steps_done"] for r in rows),
            "nonfinite_env_steps": sum(r["nonfinite_env_steps"] for r in rows),
            "robot_z_min": pick(min, "robot_z_min"), "robot_z_max": pick(max, "robot_z_max"),
            "lowest_robot_geom_centre_z": pick(min, "lowest_robot_geom_centre_z"),
            "max_abs_qvel": pick(max, "max_abs_qvel"),
            "deepest_floor_contact_m": pick(min, "deepest_floor_contact_m"),
            "floor_contact_env_steps_counted": counted,
            "env_steps_floor_contact_below": dict(zip(map(str, PEN_EDGES), map(int, below)))}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--record", required=True, help="the repo's stability record: what is done already")
    p.add_argument("--envs", nargs="+", required=True)
    p.add_argument("--block", type=int, default=192, help="envs per block (one 1000-step episode each)")
    p.add_argument("--chunk", type=int, default=250, help="agent steps per jitted scan")
    p.add_argument("--budget-s", type=float, default=520.0, help="start no block predicted to end later than this")
    p.add_argument("--target", type=int, default=TARGET, help="episodes per env")
    p.add_argument("--out", required=True, help="JSON lines, one per finished block (appended)")
    a = p.parse_args(argv)
    unknown = [e for e in a.envs if e not in envs_mjx.ENV_NAMES]
    if unknown:
        p.error(f"unknown env(s) {', '.join(unknown)}; choose from {', '.join(envs_mjx.ENV_NAMES)}")
    if min(a.block, a.chunk, a.target) < 1 or EPISODE % a.chunk or a.budget_s <= 0:
        p.error(f"--block, --chunk, --target and --budget-s must be positive and --chunk must divide {EPISODE}")
    try:
        with open(a.record) as f:
            record = json.load(f)
    except (OSError, ValueError) as e:
        sys.exit(f"{a.record}: cannot read the stability record ({e})")
    deadline = time.time() + a.budget_s

    def save(row: dict) -> None:
        with open(a.out, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"{row['env']}: block seed {row['seed']}, {row['episodes']} episodes in {row['seconds']} s "
              f"(first chunk {row['first_chunk_s_incl_compile']} s), {row['nonfinite_env_steps']} non-finite, "
              f"z {row['robot_z_min']}-{row['robot_z_max']}", flush=True)

    for env in a.envs:
        sizes, seeds = plan(record, env, a.block, a.target)
        print(f"{env}: {episodes_done(record, env)} of {a.target} episodes done; {len(sizes)} block(s) to go",
              flush=True)
        if sizes:
            run_blocks(env, sizes, seeds, a.chunk, deadline, save)


if __name__ == "__main__":
    main()
