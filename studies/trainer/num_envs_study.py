"""Does learning depend on --num-envs at an equal budget? A study on the toy task, with the real loop.

With utd 1 an iteration steps `num_envs` envs and then makes `num_envs` updates. Env steps and
updates per member are therefore fixed by the budget. What `num_envs` changes is how stale the
data is: an iteration's updates train on transitions from a policy up to `num_envs` updates old,
and the policy acts only between iterations. This study trains each algorithm to the same env-step
budget at several values of `num_envs`, with the production `Trainer` (seeds vmapped as members).
It then scores the mean-action policy against the toy task's scripted optimum.

    python -m studies.trainer.num_envs_study --out results/trainer/num_envs_study.json

The toy task's hyperparameters are those of the learning tests (`toy_env.toy_hparams`: lr 1e-3,
γ 0.95, α₀ 0.1; 2×64 networks), because the paper's do not learn the toy task in a CPU budget. The question is only
whether `num_envs` matters at a fixed budget.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from opac2_jax import algos
from opac2_jax.testing import rollouts
from opac2_jax.training.loop import LoopSpec, Trainer
from opac2_jax.testing.toy_env import TOY_BETA as BETA, ToyPointGoal, toy_hparams

def toy_hparams_for(algo, members: int):
    """The toy task's fast hyperparameters (opac2_jax.testing.toy_env.toy_hparams), broadcast over `members`."""
    return jax.tree.map(lambda x: jnp.full((members,), x, jnp.float32), toy_hparams(algo))


def run_one(algo_name: str, num_envs: int, steps: int, random_steps: int, seeds: int, batch_size: int) -> dict:
    """Train `seeds` members for `random_steps` of uniform actions and then `steps` of learning (one
    update per env step) at `num_envs`; score their mean-action policy."""
    if steps % num_envs or random_steps % num_envs:
        raise ValueError(f"--steps {steps} and --random-steps {random_steps} must be multiples of num_envs {num_envs}")
    env = ToyPointGoal()
    algo = algos.get(algo_name)
    total = random_steps + steps
    spec = LoopSpec(num_envs=num_envs, utd=1, batch_size=batch_size, buffer_size=total,
                    val_buffer_size=1, val_every=0, initial_steps=random_steps, update_after=random_steps,
                    chunk_iterations=total // num_envs)
    trainer = Trainer(env, algo, algo.Config(hidden=(64, 64)), spec)
    state = trainer.init(jax.random.split(jax.random.PRNGKey(0), seeds), toy_hparams_for(algo, seeds))
    t = time.perf_counter()
    state, metrics = trainer.chunk(state)
    jax.block_until_ready(state)
    seconds = time.perf_counter() - t
    key = jax.random.PRNGKey(123)

    def score(ts):
        return rollouts.episode_returns(env, lambda o, k: algo.act(ts, o, k, True), key, BETA)["reward"]

    rewards = np.asarray(jax.jit(jax.vmap(score))(state.members.train))
    return {"algo": algo_name, "num_envs": num_envs, "steps": steps, "updates": int(np.asarray(metrics["updates"])[0]),
            "rewards": rewards.tolist(), "mean": float(rewards.mean()), "std": float(rewards.std(ddof=1)) if seeds > 1 else None,
            "seconds_with_compile": seconds}


def markdown(rows: Sequence[dict], scripted: float, still: float) -> str:
    """One row per (algo, num_envs): mean ± std over seeds, and the share of the still→optimum gap."""
    lines = ["| algo | num_envs | updates per member | reward (mean ± std over seeds) | share of the gap still → scripted |",
             "|---|---|---|---|---|"]
    for r in rows:
        share = (r["mean"] - still) / (scripted - still)
        spread = f" ± {r['std']:.2f}" if r["std"] is not None else ""
        lines.append(f"| {r['algo']} | {r['num_envs']} | {r['updates']:,} | {r['mean']:.2f}{spread} | {share:.3f} |")
    return "\n".join(lines) + f"\n\nScripted optimum {scripted:.2f}; standing still {still:.2f}.\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.trainer.num_envs_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=pathlib.Path, required=True, help="JSON file to write (refused if it exists)")
    p.add_argument("--algos", default="opac2,sac")
    p.add_argument("--num-envs", default="1,4,16,64,256")
    p.add_argument("--steps", type=int, default=4096, help="env steps (= updates) per member after the random phase")
    p.add_argument("--random-steps", type=int, default=256)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--batch-size", type=int, default=128)
    a = p.parse_args(argv)
    if a.out.exists():
        print(f"{p.prog}: error: {a.out} exists; remove it or choose another --out", file=sys.stderr)
        return 2
    try:
        sizes = [int(x) for x in a.num_envs.split(",")]
        if a.seeds < 1 or a.steps < 1 or min(sizes) < 1:
            raise ValueError("--seeds, --steps and every --num-envs must be at least 1")
        rows = [run_one(algo, e, a.steps, a.random_steps, a.seeds, a.batch_size)
                for algo in a.algos.split(",") for e in sizes]
    except ValueError as err:
        print(f"{p.prog}: error: {err}", file=sys.stderr)
        return 2
    env = ToyPointGoal()
    key = jax.random.PRNGKey(123)
    scripted = float(rollouts.episode_returns(env, lambda o, k: env.scripted_action(o), key, BETA)["reward"])
    still = float(rollouts.episode_returns(env, lambda o, k: 0.0 * o[..., :1], key, BETA)["reward"])
    result = {"settings": vars(a) | {"out": str(a.out)}, "scripted": scripted, "still": still, "rows": rows,
              "device": str(jax.devices()[0])}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1) + "\n")
    print(markdown(rows, scripted, still))
    return 0


if __name__ == "__main__":
    sys.exit(main())
