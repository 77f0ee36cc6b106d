"""Agent-steps/s of `envs_mjx.gym`'s vector env, per output type, against stepping envs_mjx directly
and against Safety-Gymnasium's own vector env.

    python -m studies.envs.gym_benchmark [--env PointGoal2] [--sizes 1024,8192] [--steps 100]
                                         [--outputs numpy,torch,jax] [--direct scan,loop] [--out g.json]

Random actions, the same for every path. `direct_scan`: jit(vmap(step)) inside lax.scan, `--steps`
steps per call (`studies.envs.benchmark`'s measure); `direct_loop`: the same
jit(vmap(step)) called once per step from Python; `gym_<output>`: `make_vec(...).step(actions)`
with actions in the output's own type (auto-reset and output conversion included, no reset falls in
the timed steps at the 1000-step limit). The baseline is Safety-Gymnasium 1.0.0's vector env on the
same task (`SafetyPointGoal2-v0` ...): `sgn_sync`, one process, and `sgn_async`, a worker process
per env (up to `--sgn-max-procs` envs), run by `studies/envs/sgn_vector_bench.py` in the
`--sgn-venv` (skipped, with the reason in the JSON, where that venv is absent).
`ratio_vs_sgn` = agent-steps/s / the faster Safety-Gymnasium mode at the same num_envs, same run.

The outputs belong to the caller: `gym_numpy` copies the program's outputs into writable host
arrays, and reports that copy (`copy_ms_per_step`: every array of one step's outputs copied
as the adapter copies them, timed alone over `--copy-repeats`) against its step
(`copy_frac_of_step`). `gym_torch` and `gym_jax` make no host copy (DLPack wraps the program's
own output buffers).
CPU: python -m studies.envs.gym_benchmark --sizes 16,64 --steps 30 --out results/envs/gym_bench_cpu.json
The copy at the GPU sizes, on a CPU: python -m studies.envs.gym_benchmark --sizes 1024,8192 --steps 3
    --repeats 2 --outputs numpy,torch --direct none --out results/envs/gym_copy_cpu.json
GPU: python -m studies.envs.gym_benchmark --out results/envs/gym_bench_gpu.json   (1024,8192 by default)
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import subprocess
import sys
import time

import jax
import numpy as np

import envs_mjx
from envs_mjx import gym
from studies.envs.benchmark import bench_mjx

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _timed(step_once, sync, steps: int, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for t in range(steps):
            out = step_once(t)
        sync(out)
        times.append(time.perf_counter() - t0)
    return times


def _result(num_envs: int, steps: int, compile_s: float, times: list[float]) -> dict:
    dt = float(np.median(times))
    return {"num_envs": num_envs, "compile_s": compile_s, "agent_steps_per_s": num_envs * steps / dt,
            "ms_per_agent_step": 1e3 * dt / steps, "call_s": times}


def bench_direct_loop(env, num_envs: int, acts: list, repeats: int) -> dict:
    """jit(vmap(env.step)) called from Python once per step, no auto-reset."""
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    t0 = time.perf_counter()
    step = jax.jit(jax.vmap(env.step)).lower(state, acts[0]).compile()
    compile_s = time.perf_counter() - t0
    box = [jax.block_until_ready(step(state, acts[0]))]  # warm-up

    def once(t):
        box[0] = step(box[0], acts[t])
        return box[0]
    return _result(num_envs, len(acts), compile_s, _timed(once, jax.block_until_ready, len(acts), repeats))


def copy_seconds(out: tuple, repeats: int) -> float:
    """Seconds to copy every array of one step's NumPy outputs as the adapter does (`np.array`)."""
    arrays = [x for x in (*out[:-1], *out[-1].values()) if isinstance(x, np.ndarray)]
    t0 = time.perf_counter()
    for _ in range(repeats):
        [np.array(x) for x in arrays]
    return (time.perf_counter() - t0) / repeats


def bench_gym(name: str, num_envs: int, output: str, acts: np.ndarray, repeats: int, max_episode_steps,
              copy_repeats: int = 20) -> dict:
    """`make_vec(..., output=output).step` with actions of the output's type; NumPy: the copy's cost too."""
    envs = gym.make_vec(name, num_envs, output=output, max_episode_steps=max_episode_steps)
    t0 = time.perf_counter()
    envs.reset(seed=0)
    envs.step(acts[0])  # compiles reset and step (or finds them compiled for this configuration)
    compile_s = time.perf_counter() - t0
    if output == "torch":
        import torch
        typed = [torch.from_numpy(a) for a in acts]
    else:
        typed = list(acts) if output == "numpy" else [jax.device_put(a, envs.device) for a in acts]
    sync = jax.block_until_ready if output == "jax" else (lambda out: None)  # numpy, torch: already there
    res = _result(num_envs, len(acts), compile_s, _timed(lambda t: envs.step(typed[t])[0], sync, len(acts), repeats))
    if output == "numpy":
        copy_s = copy_seconds(envs.step(typed[0]), copy_repeats)
        res.update(copy_ms_per_step=1e3 * copy_s, copy_frac_of_step=copy_s / (1e-3 * res["ms_per_agent_step"]))
    envs.close()
    return res


def bench_sgn(venv: pathlib.Path, name: str, num_envs: int, steps: int, max_procs: int) -> dict:
    """Safety-Gymnasium's vector env in its own venv; {"skipped": why} where it cannot run."""
    python = venv / "bin" / "python"
    if not python.exists():
        return {"skipped": f"no Safety-Gymnasium venv at {venv} (see /work/shared/docs/reference_oracle.md)"}
    modes = "sync,async" if num_envs <= max_procs else "sync"
    cmd = [str(python), str(ROOT / "studies" / "envs" / "sgn_vector_bench.py"), "--env", f"Safety{name}-v0",
           "--num-envs", str(num_envs), "--steps", str(steps), "--modes", modes]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        return {"skipped": f"exit {res.returncode}: {res.stderr.strip().splitlines()[-1:]}"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    gpu = jax.default_backend() != "cpu"
    p.add_argument("--env", default="PointGoal2", choices=envs_mjx.ENV_NAMES)
    p.add_argument("--sizes", default="1024,8192" if gpu else "16,64", help="comma list of num_envs")
    p.add_argument("--steps", type=int, default=100 if gpu else 30, help="timed agent steps per repeat")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats per path (median reported)")
    p.add_argument("--outputs", default="numpy,torch,jax", help="comma list of gym outputs (torch where importable)")
    p.add_argument("--direct", default="scan,loop", help="comma list of direct paths: scan, loop (or none)")
    p.add_argument("--max-episode-steps", type=int, default=None, help="the gym env's time limit (default 1000)")
    p.add_argument("--copy-repeats", type=int, default=20, help="timed copies of one step's NumPy outputs")
    p.add_argument("--sgn-venv", type=pathlib.Path, default=ROOT / ".venv-sgn", help="Safety-Gymnasium 1.0.0 venv")
    p.add_argument("--sgn-steps", type=int, default=50, help="timed steps of the Safety-Gymnasium baseline")
    p.add_argument("--sgn-max-procs", type=int, default=16, help="largest num_envs run with a process per env")
    p.add_argument("--out", default=None, help="write the JSON here")
    a = p.parse_args(argv)
    outputs = [o for o in a.outputs.split(",") if o]
    direct = set(a.direct.split(",")) - {"none"}
    if direct - {"scan", "loop"}:
        p.error(f"--direct: unknown path(s) {sorted(direct - {'scan', 'loop'})}; valid: scan, loop, none")
    for o in outputs:
        if o not in gym.OUTPUTS:
            p.error(f"--outputs: unknown output {o!r}; valid outputs: {', '.join(gym.OUTPUTS)}")
    if "torch" in outputs:
        try:
            import torch  # noqa: F401
        except ImportError:
            print("torch is not importable: the torch output is left out", flush=True)
            outputs.remove("torch")
    dev = jax.devices()[0]
    record = {"command": "python -m studies.envs.gym_benchmark " + " ".join(argv if argv is not None else sys.argv[1:]),
              "device": str(dev), "device_kind": getattr(dev, "device_kind", ""), "backend": jax.default_backend(),
              "jax": jax.__version__, "host": platform.node(), "cpu_count": os.cpu_count(),
              "date": time.strftime("%Y-%m-%d %H:%M"), "env": a.env, "steps": a.steps, "runs": []}
    for n in (int(s) for s in a.sizes.split(",")):
        env = envs_mjx.make(a.env, nworld=n)  # MuJoCo Warp sizes its shared contact pool for the n worlds
        acts = np.random.default_rng(n).uniform(-1, 1, (a.steps, n, env.action_size)).astype(np.float32)
        run = {"num_envs": n}
        if "scan" in direct:
            run["direct_scan"] = bench_mjx(env, n, a.steps, a.repeats)
        if "loop" in direct:
            run["direct_loop"] = bench_direct_loop(env, n, [jax.device_put(x) for x in acts], a.repeats)
        for o in outputs:
            run[f"gym_{o}"] = bench_gym(a.env, n, o, acts, a.repeats, a.max_episode_steps, a.copy_repeats)
        sgn = bench_sgn(a.sgn_venv, a.env, n, a.sgn_steps, a.sgn_max_procs)
        run["sgn"] = sgn
        if "skipped" in sgn:
            print(f"  Safety-Gymnasium baseline skipped: {sgn['skipped']}", flush=True)
        best = max((sgn[m]["agent_steps_per_s"] for m in ("sync", "async") if m in sgn), default=None)
        for key, r in run.items():
            if isinstance(r, dict) and "agent_steps_per_s" in r:
                r["ratio_vs_sgn"] = r["agent_steps_per_s"] / best if best else None
                print(f"  num_envs={n:6d} {key:12s} {r['agent_steps_per_s']:10.0f} agent-steps/s "
                      f"compile {r.get('compile_s', 0):.1f}s" + (f" x{r['ratio_vs_sgn']:.2f} vs Safety-Gymnasium"
                                                                   if best else "")
                      + (f" copy {r['copy_ms_per_step']:.3f} ms/step ({100 * r['copy_frac_of_step']:.2g} % of the step)"
                         if "copy_ms_per_step" in r else ""), flush=True)
        for m in ("sync", "async"):
            if m in sgn:
                print(f"  num_envs={n:6d} sgn_{m:8s} {sgn[m]['agent_steps_per_s']:10.0f} agent-steps/s "
                      f"({sgn[m]['processes']} processes)", flush=True)
        record["runs"].append(run)
        if a.out:  # after every size, so a run cut off keeps what it measured
            pathlib.Path(a.out).write_text(json.dumps(record, indent=1))
    return record


if __name__ == "__main__":
    main()
