"""What the constraint solver costs per agent step, robot by robot: the limit on GPU latency.

    python -m studies.envs.solver_stats [--envs PointGoal2,CarGoal2,DoggoGoal2] [--steps 300] [--out s.json]

At small batch an MJX step on a GPU is bound by the number of sequential kernels, and most of
them are the Newton solve of each substep. MJX runs it as a `while_loop` over iterations that
stops only when every env of the batch has converged (or at `iterations`), and each iteration's
line search is a `scan` of exactly `ls_iterations` steps (its early exit is a `cond`, which vmap
turns into a select). So one agent step costs about substeps x iterations x ls_iterations
line-search steps whatever the batch. This tool steps each env's own model (the env's default
physics) in MuJoCo C with random actions and reports what the solve really needs there: Newton
iterations and line-search evaluations per substep, and the constraint rows, next to the MJX
model's static row count (with and without the broadphase cull, `studies.envs.cull_check`). If C
needed far fewer iterations than the caps, lowering them would be free; the figures say it does not.
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np

import envs_mjx
from studies.envs.fidelity import CSim, constraint_rows


def _summary(x: list[int]) -> dict:
    a = np.asarray(x)
    return {"mean": round(float(a.mean()), 2), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": int(a.max())}


def solver_stats(name: str, steps: int, layouts: int, seed: int = 0) -> dict:
    """MuJoCo C at the env's own settings: the solve's real iterations, line-search evaluations and rows."""
    env = envs_mjx.make(name)
    sim = CSim(env, env.physics)
    niter, neval, nefc, ncon = [], [], [], []

    def record(d):
        n = int(d.solver_niter[0])
        niter.append(n)
        evals = [int(d.solver[i].neval) for i in range(min(n, mujoco.mjNSOLVER))]
        neval.append(max(evals) if evals else 0)
        nefc.append(int(d.nefc))
        ncon.append(int(d.ncon))

    sim.random_rollouts(range(seed, seed + layouts), steps, record)
    mjx_rows = constraint_rows(env.mj_model)
    mjx_rows_no_cull = constraint_rows(envs_mjx.make(name, max_geom_pairs=-1).mj_model)
    ph = env.physics
    return {"env": name, "physics": ph.label(), "substeps": ph.substeps, "iterations_cap": ph.iterations,
            "ls_iterations_cap": ph.ls_iterations, "layouts": layouts, "agent_steps_per_layout": steps,
            "c_newton_iterations_per_substep": _summary(niter),
            "c_max_linesearch_evals_per_iteration": _summary(neval),
            "c_constraint_rows": _summary(nefc), "c_contacts": _summary(ncon),
            "mjx_constraint_rows_static": mjx_rows, "mjx_constraint_rows_static_without_cull": mjx_rows_no_cull,
            "mjx_linesearch_steps_per_agent_step_at_caps": ph.substeps * ph.iterations * ph.ls_iterations}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="PointGoal2,CarGoal2,DoggoGoal2", help="comma list of env names")
    p.add_argument("--steps", type=int, default=300, help="agent steps per layout")
    p.add_argument("--layouts", type=int, default=2)
    p.add_argument("--out", default=None, help="write the JSON here")
    args = p.parse_args()
    rows = []
    for name in args.envs.split(","):
        r = solver_stats(name, args.steps, args.layouts)
        rows.append(r)
        it, ls = r["c_newton_iterations_per_substep"], r["c_max_linesearch_evals_per_iteration"]
        print(f"{name:12s} {r['physics']}: C Newton iterations/substep mean {it['mean']} p99 {it['p99']:.0f} "
              f"max {it['max']} (cap {r['iterations_cap']}); line-search evals/iteration mean {ls['mean']} "
              f"p99 {ls['p99']:.0f} max {ls['max']} (cap {r['ls_iterations_cap']}); rows C mean "
              f"{r['c_constraint_rows']['mean']:.0f}, MJX static {r['mjx_constraint_rows_static']} "
              f"({r['mjx_constraint_rows_static_without_cull']} without the cull); "
              f"MJX line-search steps per agent step {r['mjx_linesearch_steps_per_agent_step_at_caps']}",
              flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"command": "python -m studies.envs.solver_stats " + " ".join(
                f"--{k} {v}" for k, v in vars(args).items() if v is not None), "mujoco": mujoco.__version__,
                "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
