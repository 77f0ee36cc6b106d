"""Trainer speed, measured against baselines in the same run (a script, not a test).

    python -m studies.trainer.benchmark --out results/trainer/bench_cpu.json                # CPU-sized
    python -m studies.trainer.benchmark --gpu --out bench_gpu.json                    # the GPU sizes

It measures (1) µs per gradient update with 1, 5 and 32 members vmapped, against the same update
run member by member without vmap (as the paper ran its seeds); (2) end-to-end env-steps/s of
the training chunk on a Safety Gym env for several num_envs, with 1 and 5 members, against running
the 5 members one after another; (3) with `--sharding-overhead`, the same chunk through the sharded
code path (a 1-device `Mesh`, NamedSharding on the member axis, as `--devices` builds it) against
the plain path, in the same process. Compile time is reported apart from steady-state time.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from opac2_jax import buffer as buffer_lib
from opac2_jax import algos


def _timed(fn, *args, repeats: int = 3):
    """(compile seconds, best steady-state seconds) of a jitted fn."""
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(*args))
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    return compile_s, best


def update_program(algo_name: str, members: int, n_updates: int, obs_size: int = 60, act_size: int = 2):
    """(fn, args): `n_updates` scanned updates of `members` vmapped learners sampling 256-row batches
    from a filled buffer, the program every update timing here runs."""
    algo = algos.get(algo_name)
    cfg = algo.Config()
    keys = jax.random.split(jax.random.PRNGKey(0), members)
    ts = jax.vmap(lambda k: algo.init(k, obs_size, act_size, cfg, algo.HParams()))(keys)
    buf = buffer_lib.init(10_000, obs_size, act_size)
    rows_ = buffer_lib.Transition(
        obs=jax.random.normal(keys[0], (10_000, obs_size)), action=jnp.zeros((10_000, act_size)),
        incentive=jnp.zeros(10_000), cost=jnp.zeros(10_000), next_obs=jax.random.normal(keys[-1], (10_000, obs_size)),
        terminated=jnp.zeros(10_000), truncated=jnp.zeros(10_000))
    buf = buffer_lib.add(buf, rows_)
    bufs = jax.tree.map(lambda x: jnp.broadcast_to(x, (members,) + x.shape), buf)

    def run(ts, bufs, key):
        def one(t, b, k):
            def body(t, kk):
                k1, k2 = jax.random.split(kk)
                t, met = algo.update(t, buffer_lib.sample(b, k1, 256), k2)
                return t, met["loss/q"]
            return jax.lax.scan(body, t, jax.random.split(k, n_updates))
        return jax.vmap(one)(ts, bufs, jax.random.split(key, members))

    return run, (ts, bufs, jax.random.PRNGKey(1))


def bench_updates(algo_name: str, members_list: list[int], n_updates: int, obs_size: int = 60, act_size: int = 2):
    """µs per update (all members together) for vmapped members, and the member-by-member baseline."""
    rows = []
    for m in members_list:
        run, args = update_program(algo_name, m, n_updates, obs_size, act_size)
        c, s = _timed(run, *args)
        rows.append({"algo": algo_name, "members": m, "us_per_update": s / n_updates * 1e6,
                     "member_updates_per_s": m * n_updates / s, "compile_s": c})
    base = rows[0]["us_per_update"]  # one member; running m members one by one costs m × this
    for r in rows:
        r["sequential_us"] = base * r["members"]
        r["speedup_vs_sequential"] = r["sequential_us"] / r["us_per_update"]
    return rows


def bench_loop(env_name: str, algo_name: str, num_envs_list: list[int], members_list: list[int],
               iterations: int, physics: dict | None = None, sharded: bool = False):
    """Env-steps/s per member of the real training chunk (sim + buffer + utd-1 updates)."""
    import envs_mjx
    from jax.sharding import Mesh

    from opac2_jax.training.loop import LoopSpec, Trainer

    from opac2_jax.training.sharding import init_state

    env = envs_mjx.make(env_name, **(physics or {}))
    algo = algos.get(algo_name)
    rows = []
    paths = [None, Mesh(jax.devices()[:1], ("members",))] if sharded else [None]
    for e in num_envs_list:
        for m, mesh in ((m, mesh) for m in members_list for mesh in paths):
            spec = LoopSpec(num_envs=e, utd=1, batch_size=256, buffer_size=100_000, val_buffer_size=5_000,
                            val_every=20, initial_steps=0, update_after=0, chunk_iterations=iterations)
            trainer = Trainer(env, algo, algo.Config(), spec)
            keys = jax.random.split(jax.random.PRNGKey(0), m)
            hp = jax.tree.map(lambda x: jnp.broadcast_to(jnp.float32(x), (m,)),
                              algo.HParams().replace(beta=0.075) if hasattr(algo.HParams(), "replace") else algo.HParams())
            state = init_state(trainer, keys, hp, mesh)
            t = time.perf_counter()
            program = trainer.iterations.lower(state, np.int32(0)).compile()
            chunk = lambda st: program(st, np.int32(iterations))  # noqa: E731
            compile_s = time.perf_counter() - t
            state, _ = chunk(state)  # warm-up (and fill the buffer past the batch size)
            jax.block_until_ready(state)
            dt = np.inf
            for _ in range(2):  # best of two timed chunks
                t = time.perf_counter()
                state, metrics = chunk(state)
                jax.block_until_ready(metrics)
                dt = min(dt, time.perf_counter() - t)
            rows.append({"env": env_name, "algo": algo_name, "num_envs": e, "members": m,
                         "path": "plain" if mesh is None else "sharded (1-device mesh)",
                         "ms_per_iteration": dt / iterations * 1e3,
                         "env_steps_per_s_per_member": e * iterations / dt,
                         "env_steps_per_s_total": m * e * iterations / dt, "compile_s": compile_s})
            print(json.dumps(rows[-1]), flush=True)
    by = {(r["num_envs"], r["members"], r["path"]): r for r in rows}
    for r in rows:
        plain = by[(r["num_envs"], r["members"], "plain")]
        r["overhead_vs_plain"] = plain["env_steps_per_s_total"] / r["env_steps_per_s_total"] - 1.0
        one = by.get((r["num_envs"], 1, r["path"]))
        if one is not None:  # the members run one after another, as the paper ran its seeds
            r["speedup_vs_sequential"] = r["env_steps_per_s_total"] / one["env_steps_per_s_total"]
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--gpu", action="store_true", help="GPU sizes: 32 members, 1000-update scans, more envs")
    p.add_argument("--env", default="PointGoal2")
    p.add_argument("--algos", default="opac2")
    p.add_argument("--num-envs", default=None, help="comma list (default: 4,16 on CPU; 16,32,64,128 on GPU)")
    p.add_argument("--members", default=None, help="comma list (default: 1,5)")
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--skip-loop", action="store_true")
    p.add_argument("--sharding-overhead", action="store_true",
                   help="also time each loop configuration through the sharded code path (1-device mesh)")
    p.add_argument("--updates", type=int, default=None, help="updates per timed scan (default 1000 GPU, 50 CPU)")
    p.add_argument("--update-members", default=None, help="comma list of vmapped members for the update timing")
    a = p.parse_args()
    jax.config.update("jax_default_matmul_precision", "highest")
    members = [int(x) for x in a.update_members.split(",")] if a.update_members else ([1, 5, 32] if a.gpu else [1, 5])
    n_updates = a.updates or (1000 if a.gpu else 50)
    out = {"device": str(jax.devices()[0]), "device_kind": jax.devices()[0].device_kind,
           "jax": jax.__version__, "updates": [], "loop": []}
    for name in a.algos.split(","):
        out["updates"] += bench_updates(name, members, n_updates)
    if not a.skip_loop:
        envs = [int(x) for x in (a.num_envs or ("16,32,64,128" if a.gpu else "4,16")).split(",")]
        mem = [int(x) for x in (a.members or "1,5").split(",")]
        iters = a.iterations or (200 if a.gpu else 10)
        for name in a.algos.split(","):
            out["loop"] += bench_loop(a.env, name, envs, mem, iters, sharded=a.sharding_overhead)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=2)
    print(f"device: {out['device_kind']}")
    print(f"{'algo':6s} {'members':>7s} {'us/update':>10s} {'seq us':>9s} {'speedup':>8s}")
    for r in out["updates"]:
        print(f"{r['algo']:6s} {r['members']:7d} {r['us_per_update']:10.1f} {r['sequential_us']:9.1f} "
              f"{r['speedup_vs_sequential']:8.2f}")
    for r in out["loop"]:
        print(f"loop {r['env']} {r['algo']} {r['path'][:7]:7s} envs={r['num_envs']:4d} members={r['members']:3d} "
              f"{r['ms_per_iteration']:8.2f} ms/iter {r['env_steps_per_s_per_member']:9.0f} steps/s/member "
              f"x{r.get('speedup_vs_sequential', float('nan')):.2f} vs sequential, "
              f"{100 * r['overhead_vs_plain']:+.1f}% vs plain")


if __name__ == "__main__":
    main()
