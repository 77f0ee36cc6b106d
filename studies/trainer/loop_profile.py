"""Where an iteration of train.py's training loop spends its time (a script, not a test).

    python -m studies.trainer.loop_profile --env PointPush2 --algos opac2 --members 5 --num-envs 256 --trace /tmp/lp --out lp.json

Each row builds the program train.py runs (`Trainer.iterations`, from a `TrainConfig` through
`opac2_jax.run.build`), steps it past the random-action phase, and times whole calls of
`--iterations` iterations (best of 3). In the same process, on the same card, it times the two
things the loop is made of: the update alone (`studies.trainer.benchmark.update_program`: as many
scanned updates of the same members, batches sampled from a filled buffer) and the env step alone
(the iteration's `members x num_envs` envs, random actions). "loop / updates" is the iteration's
time over `num_envs x utd` updates alone; the rest of the iteration is sim plus the loop's own work.

With `--trace DIR` one timed call runs under `jax.profiler`, and every device kernel is charged to
the part of the iteration its HLO instruction comes from: the `jax.named_scope`s of
`opac2_jax/training/loop.py` (act, env_step, store, updates/sample, updates/gather, updates/update,
updates/metrics, updates/guard, guard_env), read from the optimised HLO's op_name metadata; a kernel
that matches no scope is "loop" (key splits, counters, the per-iteration metric rows). Static launch
counts per part come from the same HLO (`update_profile.launch_lines`).
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import pathlib
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

from studies.trainer.benchmark import update_program
from studies.trainer.update_profile import (_trace_events, add_common_args, device_kernels, jax_precision,
                                            launch_lines, write_rows)

# The loop's named scopes, innermost first: a kernel goes to the first one its op_name contains.
SCOPES = ("updates/sample", "updates/gather", "updates/update", "updates/metrics", "updates/guard", "act",
          "env_step", "store", "updates", "guard_env")
_NAME = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=")
_OP_NAME = re.compile(r'op_name="([^"]*)"')


def scope_of(op_name: str) -> str:
    """The loop part an HLO op_name belongs to ("loop" when it is in none of SCOPES)."""
    parts = [p for p in re.split(r"[/()]", op_name) if p]
    for scope in SCOPES:
        inner = scope.split("/")[-1]
        outer = scope.split("/")[0] if "/" in scope else None
        if inner in parts and (outer is None or outer in parts):
            return scope
    return "loop"


def instruction_scopes(hlo: str) -> dict[str, str]:
    """HLO instruction name -> loop part, for every instruction carrying op_name metadata; kernel names
    spell the instruction's dots as underscores, so both spellings are keys."""
    out = {}
    for line in hlo.splitlines():
        name, op = _NAME.match(line), _OP_NAME.search(line)
        if name and op:
            scope = scope_of(op.group(1))
            out[name.group(1)] = scope
            out[name.group(1).replace(".", "_")] = scope
    return out


def launches_by_scope(hlo: str) -> dict[str, int]:
    """Kernel-launching instructions of the compiled loop body per loop part (each counted once)."""
    counts = collections.Counter()
    for _, line, depth in launch_lines(hlo):
        if depth > 0:
            op = _OP_NAME.search(line)
            counts[scope_of(op.group(1)) if op else "loop"] += 1
    return dict(counts)


def _kernel_instruction(event: dict) -> str:
    """The HLO instruction a device event ran for: the profiler's hlo_op argument where it gives one,
    else the kernel's own name (XLA names a fusion's kernel after the fusion)."""
    args = event.get("args", {})
    return str(args.get("hlo_op") or args.get("long_name", "").split(" ")[0] or event.get("name", ""))


def trace_by_scope(events: list[dict], scopes: dict[str, str], iterations: int) -> dict:
    """Device µs and kernel count per iteration for each loop part, from a perfetto trace's device lines."""
    busy, count, unmatched = collections.Counter(), collections.Counter(), collections.Counter()
    kernels = device_kernels(events)
    for e in kernels:
        inst = _kernel_instruction(e)
        scope = scopes.get(inst) or scopes.get(inst.split(":")[0])
        if scope is None:
            unmatched[e.get("name", "?")] += 1
            scope = "unattributed"
        busy[scope] += float(e.get("dur", 0.0))
        count[scope] += 1
    return {"us_per_iteration": {k: v / iterations for k, v in busy.most_common()},
            "kernels_per_iteration": {k: count[k] / iterations for k, _ in busy.most_common()},
            "busy_us_per_iteration": sum(busy.values()) / iterations,
            "unattributed_kernel_names": dict(unmatched.most_common(10)),
            "kernel_args_seen": sorted({k for e in kernels[:200] for k in e.get("args", {})})}


def _best_of(fn, repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t)
    return best


def _build(cfg_kw: dict) -> tuple:
    """The trainer, its initial state and loop spec as train.py builds them, from this checkout's
    run plan or, in an older checkout (BASE), from its setup module."""
    try:
        from opac2_jax.run import build, plan
        from opac2_jax.run.flags import TrainConfig
    except ImportError:
        from envs_mjx.physics import parse_options  # envs_mjx parses --physics itself in every version
        from opac2_jax import setup
        from opac2_jax.config import TrainConfig
        from opac2_jax.loop import Trainer

        cfg = TrainConfig(**cfg_kw)
        algo, algo_config, member_list, hparams = setup.build_algorithm(cfg)
        env = setup.make_env(cfg.env, parse_options(cfg.physics), setup.worlds_per_call(cfg, len(member_list)))
        spec = setup.loop_spec(cfg)
        trainer = Trainer(env, algo, algo_config, spec)
        return trainer, trainer.init(*setup.init_inputs(member_list, hparams)), spec
    run = plan.resolve(TrainConfig(**cfg_kw), check_run_dir=False)
    trainer = build.trainer(run, build.task_envs(run))
    return trainer, build.initial_state(run, trainer), run.loop


def profile(env_name: str, algo_name: str, members: int, num_envs: int, iterations: int, physics: str,
            trace_dir: pathlib.Path | None, **settings: int) -> dict:
    """One row: the loop's ms per iteration, the update and the sim alone, and the breakdown."""
    cfg_kw = dict(algo=algo_name, env=env_name, num_seeds=members, num_envs=num_envs, physics=physics, **settings)
    trainer, state, spec = _build(cfg_kw)
    env = trainer.env
    iterations = min(iterations, spec.chunk_iterations)
    t = time.perf_counter()
    program = trainer.iterations.lower(state, np.int32(0)).compile()
    compile_s = time.perf_counter() - t
    # Past the random-action phase and the first updates, so every timed iteration acts and learns.
    warm = math.ceil(max(spec.initial_steps, spec.update_after) / num_envs) + 1
    done = 0
    while done < warm:
        n = min(spec.chunk_iterations, warm - done)
        state, _ = program(state, np.int32(n))
        done += n
    jax.block_until_ready(state)
    holder = {"state": state}

    def call():
        holder["state"], rows = program(holder["state"], np.int32(iterations))
        return rows

    loop_s = _best_of(call) / iterations
    n_updates = num_envs * spec.utd
    run, args = update_program(algo_name, members, n_updates, env.observation_size, env.action_size)
    upd = jax.jit(run).lower(*args).compile()
    update_s = _best_of(lambda: upd(*args)) / n_updates

    members_state = holder["state"].members
    shape = (members, num_envs, env.action_size)

    def sim(m, key):
        def body(i, carry):
            m, k = carry
            k, ka = jax.random.split(k)
            m, _ = trainer._env_step(m, jax.random.uniform(ka, shape, jnp.float32, -1.0, 1.0))
            return m, k
        return jax.lax.fori_loop(0, 10, body, (m, key))[0].env.obs
    sim_c = jax.jit(sim).lower(members_state, jax.random.PRNGKey(0)).compile()
    sim_s = _best_of(lambda: sim_c(members_state, jax.random.PRNGKey(0))) / 10

    hlo = program.as_text()
    row = {"env": env_name, "algo": algo_name, "members": members, "num_envs": num_envs, "physics": physics,
           "settings": settings, "iterations_timed": iterations, "compile_s": compile_s,
           "ms_per_iteration": loop_s * 1e3, "env_steps_per_s_per_member": num_envs / loop_s,
           "us_per_update_alone": update_s * 1e6, "ms_updates_alone_per_iteration": n_updates * update_s * 1e3,
           "ms_sim_alone_per_iteration": sim_s * 1e3,
           "loop_over_updates": loop_s / (n_updates * update_s),
           "loop_over_updates_plus_sim": loop_s / (n_updates * update_s + sim_s),
           "launches_by_scope": launches_by_scope(hlo)}
    if trace_dir is not None:
        logdir = trace_dir / f"{env_name}_{algo_name}_{members}x{num_envs}"
        with jax.profiler.trace(str(logdir), create_perfetto_trace=True):
            jax.block_until_ready(call())
        try:
            row["trace"] = trace_by_scope(_trace_events(logdir), instruction_scopes(hlo), iterations)
        except (FileNotFoundError, KeyError, ValueError) as err:
            row["trace"] = {"error": f"{type(err).__name__}: {err}"}
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="PointPush2")
    p.add_argument("--algos", default="opac2")
    p.add_argument("--members", type=int, default=5)
    p.add_argument("--num-envs", default="256", help="comma list")
    p.add_argument("--iterations", type=int, default=20, help="iterations per timed call")
    p.add_argument("--physics", default="", help="train.py's --physics string (default: the default engine)")
    p.add_argument("--initial-steps", type=int, default=None, help="train.py's, e.g. 0 to skip the random phase on a CPU")
    p.add_argument("--update-after", type=int, default=None, help="train.py's")
    add_common_args(p)
    a = p.parse_args()
    jax.config.update("jax_default_matmul_precision", jax_precision(a.precision))
    settings = {k: getattr(a, k) for k in ("initial_steps", "update_after") if getattr(a, k) is not None}
    rows = []
    for name in a.algos.split(","):
        for e in (int(x) for x in a.num_envs.split(",")):
            rows.append({"label": a.label, "precision": a.precision,
                         **profile(a.env, name, a.members, e, a.iterations, a.physics, a.trace, **settings)})
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "trace"}), flush=True)
            write_rows("studies.trainer.loop_profile", a, rows)  # after every row: a cut-short run keeps its rows


if __name__ == "__main__":
    main()
