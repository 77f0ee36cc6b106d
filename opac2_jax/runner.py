"""What `train.py` does: resolve the config, build the run, loop over chunks, write the run directory."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import signal
import sys
import time
import warnings
from typing import Any

import numpy as np

from opac2_jax import config as cfg_lib
from opac2_jax.config import ConfigError, TrainConfig
from opac2_jax.watchdog import Watchdog

# Settings that may differ between a run and its resume.
RESUMABLE = {"resume", "progress", "tensorboard", "total_steps", "out", "overwrite", "drop_diverged", "devices",
             "distributed", "first_chunk_timeout"}


# ---------------------------------------------------------------------------------- config & members
def parse_physics(text: str) -> dict[str, Any]:
    """--physics 'timestep=0.004,substeps=5' as envs_mjx.make options."""
    from envs_mjx.physics import parse_options

    try:
        return parse_options(text)
    except ValueError as exc:
        raise ConfigError(f"--physics: {exc}")


def build_members(cfg: TrainConfig) -> list[dict[str, Any]]:
    """Members = hyperparameter combinations × seeds, combinations outermost."""
    members = []
    for combo in cfg.members_per_seed():
        for s in range(cfg.num_seeds):
            seed = cfg.seed + s
            label = " ".join([f"seed={seed}"] + [f"{k}={v:g}" for k, v in sorted(combo.items())])
            members.append({"index": len(members), "seed": seed, "label": label, "overrides": combo})
    return members


def algo_setup(cfg: TrainConfig):
    """The algorithm module, its static Config and one HParams per member."""
    import jax.numpy as jnp

    from opac2_jax.loop import algo_module

    algo = algo_module(cfg.algo)
    static: dict[str, Any] = {"batch_size": cfg.batch_size} if "batch_size" in _fields(algo.Config) else {}
    if cfg.algo == "opac2":
        if cfg.variant != "original_sac":  # original SAC keeps its own state-dependent σ
            static["state_dependent_std"] = cfg_lib.opac2_state_dependent_std(cfg.env)
        static["variant"] = cfg.variant
        static["entropy"] = cfg.entropy
    elif cfg.num_q is not None:
        static["num_q"] = cfg.num_q
    algo_config = algo.Config(**{k: v for k, v in static.items() if k in _fields(algo.Config)})
    base = {"lr": cfg_lib.learning_rate(cfg.env), "beta": cfg_lib.BETA[cfg.env]}
    members = build_members(cfg)
    hparams = []
    for m in members:
        values = {**base, **m["overrides"]}
        hp = algo.HParams()
        unknown = [k for k in values if k not in _fields(type(hp))]
        if unknown:
            raise ConfigError(f"{cfg.algo} has no hyperparameter {unknown[0]!r}")
        hp = hp.replace(**{k: jnp.float32(v) for k, v in values.items()})
        m["hparams"] = {k: (None if math.isnan(float(getattr(hp, k))) else float(getattr(hp, k)))
                        for k in _fields(type(hp))}
        hparams.append(hp)
    return algo, algo_config, members, hparams


def _fields(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def config_to_json(cfg: TrainConfig) -> dict[str, Any]:
    return {k: (str(v) if isinstance(v, pathlib.Path) else v) for k, v in dataclasses.asdict(cfg).items()}


def config_from_json(d: dict[str, Any]) -> TrainConfig:
    fields = _fields(TrainConfig)
    kw = {k: v for k, v in d.items() if k in fields}
    for k in ("out", "resume"):
        if kw.get(k) is not None:
            kw[k] = pathlib.Path(kw[k])
    return TrainConfig(**kw)


def resolve_resume(cli: TrainConfig) -> TrainConfig:
    """The saved config of RUN_DIR, with only the settings that may change taken from the command line."""
    run_dir = cli.resume
    path = run_dir / "config.json"
    if not run_dir.is_dir():
        raise ConfigError(f"--resume {run_dir}: no such run directory")
    if not path.exists():
        raise ConfigError(f"--resume {run_dir}: not a run directory (no config.json)")
    try:
        saved = config_from_json(json.loads(path.read_text())["train_config"])
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ConfigError(f"--resume {run_dir}: config.json is unreadable ({type(exc).__name__})")
    default = TrainConfig()
    for f in _fields(TrainConfig) - RESUMABLE:
        given, kept = getattr(cli, f), getattr(saved, f)
        if given != getattr(default, f) and given != kept:
            raise ConfigError(f"--{f.replace('_', '-')}={given} conflicts with the saved run's value {kept}")
    return dataclasses.replace(saved, resume=run_dir, out=run_dir, overwrite=False, progress=cli.progress,
                               tensorboard=cli.tensorboard, drop_diverged=cli.drop_diverged,
                               first_chunk_timeout=cli.first_chunk_timeout,
                               # the saved topology unless the command line names another
                               devices=cli.devices if cli.devices != default.devices else saved.devices,
                               distributed=cli.distributed if cli.distributed != default.distributed else saved.distributed,
                               total_steps=cli.total_steps if cli.total_steps != default.total_steps else saved.total_steps)


def prepare_run_dir(cfg: TrainConfig, modify: bool = True) -> pathlib.Path:
    """Choose and check the run directory; refuse to clobber an existing run. With modify=False
    only the checks run (the other processes of a jax.distributed run; process 0 prepares)."""
    run_dir = cfg.out or pathlib.Path("runs") / f"{cfg.env}__{cfg.algo}__{time.strftime('%Y%m%d-%H%M%S')}"
    if cfg.resume is None and run_dir.exists() and any(run_dir.iterdir()):
        if not cfg.overwrite:
            raise ConfigError(f"--out {run_dir} already holds files; pass --resume {run_dir} or --overwrite")
        if not (run_dir / "config.json").exists():
            raise ConfigError(f"--overwrite refuses {run_dir}: it is not a run directory (no config.json)")
    if not modify:
        return run_dir
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"--out {run_dir} is not writable: {exc.strerror or exc}")
    if cfg.resume is None and cfg.overwrite:
        import shutil
        for child in run_dir.iterdir():
            shutil.rmtree(child) if child.is_dir() else child.unlink()
    return run_dir


def make_env(name: str, physics: dict[str, Any]):
    """A Safety Gym task from envs_mjx, or the toy env of the tests."""
    if name in cfg_lib.TEST_ENVS:
        if physics:
            raise ConfigError(f"--physics does not apply to {name}")
        from opac2_jax.toy_env import ToyPointGoal
        return ToyPointGoal()
    import envs_mjx
    try:
        return envs_mjx.make(name, **physics)
    except (ValueError, TypeError, NotImplementedError) as exc:
        raise ConfigError(str(exc).splitlines()[0])


# ---------------------------------------------------------------------------------- the run
class _Stop:
    """SIGINT/SIGTERM set a flag; the loop checkpoints after the current chunk and exits 0."""

    def __init__(self):
        self.requested = False
        self._previous = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)}

    def close(self) -> None:
        """Give the process its previous handlers back (matters when run() is called in-process)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum, frame):
        if self.requested:  # a second signal: stop now
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n[opac2-jax] {signal.Signals(signum).name} received: finishing the chunk, then checkpointing.",
              file=sys.stderr, flush=True)


def run(cfg: TrainConfig) -> pathlib.Path:
    """Train; returns the run directory. Raises ConfigError for bad input before writing anything."""
    if cfg.resume is not None:
        cfg = resolve_resume(cfg)
    cfg_lib.validate(cfg)
    physics = parse_physics(cfg.physics)
    watchdog = Watchdog(cfg.first_chunk_timeout)  # stopped on every way out, so it never outlives the run
    try:
        return _run(cfg, physics, watchdog)
    finally:
        watchdog.finish()


def _run(cfg: TrainConfig, physics: dict[str, Any], watchdog: Watchdog) -> pathlib.Path:
    """The run itself; `watchdog` learns each phase that could stall before the first chunk ends."""
    from opac2_jax import cpu_pool

    watchdog.enter("importing JAX and joining the devices")
    cpu_pool.ensure()  # before the CPU backend starts (several host devices would starve its pool)
    import jax

    from opac2_jax import distributed as dist

    dist.initialize(cfg.distributed)  # before anything touches a device

    # TF32 matmuls (XLA's "default" on Ampere and newer GPUs) change results run to run in the last
    # bits and compound over millions of updates; the default here is full fp32.
    jax.config.update("jax_default_matmul_precision", cfg.matmul_precision)
    from opac2_jax.checkpoint import CheckpointError, Checkpointer
    from opac2_jax.evaluation import Evaluator
    from opac2_jax.loop import DIVERGENCE_REASONS, LoopSpec, Trainer, summarize
    from opac2_jax.records import RunWriter

    watchdog.enter("building the env")
    env = make_env(cfg.env, physics)
    algo, algo_config, members, hparams = algo_setup(cfg)
    if cfg.resume is not None:
        run_dir = cfg.resume
        if not (run_dir / "checkpoints").exists():
            raise ConfigError(f"--resume {run_dir}: no checkpoints directory")
    # Every process checks the directory (a shared filesystem), so bad input fails everywhere at once;
    # then process 0 alone creates or clears it while the others wait.
    if dist.process_count() > 1 and cfg.out is None:
        raise ConfigError("--out is required under jax.distributed (every process must name the same directory)")
    run_dir = prepare_run_dir(cfg, modify=False)
    watchdog.enter("the other processes (run directory)")
    dist.barrier("run directory checked")
    if dist.is_primary():
        prepare_run_dir(dataclasses.replace(cfg, out=run_dir))  # the name chosen above, once
    dist.barrier("run directory ready")

    iters = max(1, cfg.chunk_steps // cfg.num_envs)
    val_every = int(round(1.0 / cfg.val_fraction)) if cfg.val_fraction > 0 else 0
    spec = LoopSpec(num_envs=cfg.num_envs, utd=cfg.utd, batch_size=cfg.batch_size, buffer_size=cfg.buffer_size,
                    val_buffer_size=cfg.val_buffer_size, val_every=val_every, initial_steps=cfg.initial_steps,
                    update_after=cfg.update_after, chunk_iterations=iters, reset_every=cfg.reset_every)
    trainer = Trainer(env, algo, algo_config, spec)
    evaluator = Evaluator(env, algo, cfg.algo, cfg.eval_episodes, cfg.q_error_horizon, cfg.batch_size)

    stacked = jax.tree.map(lambda *xs: jax.numpy.stack(xs), *hparams)
    keys = jax.numpy.stack([jax.random.PRNGKey(m["seed"]) for m in members])
    # Members of different hyperparameters but the same seed share initial keys on purpose: the
    # comparison between values is then paired, as separate runs with the same --seed would be.
    t0 = time.time()
    from opac2_jax.sharding import init_state, make_mesh

    mesh = make_mesh(cfg.devices, len(members))
    watchdog.enter(f"the initial state (Trainer.init on {1 if mesh is None else mesh.size} device(s))")
    state = init_state(trainer, keys, stacked, mesh)
    jax.block_until_ready(state)
    owned = dist.owned_members(mesh, len(members))  # the members whose metrics this process writes
    checkpointer = Checkpointer(run_dir, cfg.keep_checkpoints, cfg.buffer_checkpoint) if cfg.checkpoint_every else None
    resumed_from = None
    if cfg.resume is not None:
        watchdog.enter("restoring the checkpoint")
        try:
            state, meta = checkpointer.restore(state) if checkpointer else (None, None)
        except CheckpointError as exc:
            raise ConfigError(str(exc))
        resumed_from = int(state.step)
        if not meta.get("buffers", True):
            print("[opac2-jax] warning: this checkpoint holds no replay buffers; the resumed run is not exact.",
                  file=sys.stderr)
    elif not cfg.buffer_checkpoint:
        print("[opac2-jax] warning: --no-buffer-checkpoint: a resume from these checkpoints will not be exact.",
              file=sys.stderr)

    config_record = {
        "algo": cfg.algo, "env": cfg.env, "total_steps": cfg.total_steps, "num_envs": cfg.num_envs,
        "num_seeds": cfg.num_seeds, "variant": cfg.variant, "entropy": cfg.entropy,
        "num_q": cfg.num_q, "physics": physics,
        "algo_config": {k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
                        for k, v in dataclasses.asdict(algo_config).items()},
        "members": [{k: v for k, v in m.items() if k != "overrides"} for m in members],
        "train_config": config_to_json(dataclasses.replace(cfg, resume=None)),
        "devices": 1 if mesh is None else int(mesh.size), "processes": dist.process_count(),
        "versions": _versions(), "device": str(jax.devices()[0]), "matmul_precision": jax.config.jax_default_matmul_precision,
    }
    primary = dist.is_primary()
    if resumed_from is None and primary:
        _atomic_json(run_dir / "config.json", config_record)
    if primary:
        print_config(config_record)

    writer = RunWriter(run_dir, owned, tensorboard=cfg.tensorboard, process=dist.process_index())
    if resumed_from is not None:
        writer.trim(resumed_from)

    window = iters * cfg.num_envs  # env steps per member between two records (--chunk-steps)
    step = int(state.step)
    # The run stops exactly at --total-steps, rounded up to whole iterations of num_envs steps.
    end_step = math.ceil(cfg.total_steps / cfg.num_envs) * cfg.num_envs
    if end_step != cfg.total_steps and primary:
        print(f"[opac2-jax] --total-steps {cfg.total_steps} is not a multiple of --num-envs {cfg.num_envs}: "
              f"the run stops at {end_step:,} steps", flush=True)
    next_eval = _next_multiple(step, cfg.eval_every)
    will_eval = bool(cfg.eval_every) and step < end_step  # every run ends with an evaluation
    if resumed_from is not None and cfg.eval_every and resumed_from % cfg.eval_every:
        for f in writer.eval:  # the final evaluation of the stopped run, off the schedule of an uninterrupted one
            f.trim(resumed_from - 1)

    t_compile = time.time()
    eval_key = jax.random.PRNGKey(cfg.seed + 1_000_003)
    eval_keys_like = np.asarray(jax.random.split(eval_key, len(members)))
    watchdog.enter("compiling the chunk" + (" and the evaluation" if will_eval else ""))
    chunk, evaluate = compile_programs(trainer, evaluator, state, eval_keys_like, mesh, with_eval=will_eval)
    compile_s = time.time() - t_compile
    print(f"[opac2-jax] chunk{' and evaluation' if will_eval else ''} compiled in {compile_s:.1f} s "
          f"({iters} iterations × {cfg.num_envs} envs × {len(members)} members)", flush=True)

    stopper = _Stop()
    next_ckpt = _next_multiple(step, cfg.checkpoint_every)
    train_s = 0.0
    eval_s = 0.0
    progress = _Progress(end_step, step, enabled=cfg.progress and primary, quiet=not primary)
    final_eval: list[dict] | None = None
    reported = {int(k) for k in np.flatnonzero(dist.gather(state.members.diverged) > 0)}
    stop = False
    sizer = CallSizer(iters)
    watchdog.enter("the first chunk")
    try:
        while step < end_step and not stop:
            window_end = min(end_step, _next_multiple(step, window))
            t, rows = time.time(), []
            while step < window_end:
                count = sizer.next((window_end - step) // cfg.num_envs)
                tc = time.time()
                state, per_iter = chunk(state, np.int32(count))
                per_iter = dist.gather(per_iter)  # an all-gather between processes under jax.distributed
                sizer.record(count, time.time() - tc)
                watchdog.finish()
                rows.append({k: v[:count] for k, v in per_iter.items()})
                step += count * cfg.num_envs
                progress.advance(step)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # nan-means of metrics with no finite value
                metrics = summarize({k: np.concatenate([r[k] for r in rows]) for k in rows[0]}, xp=np)
            diverged, diverged_step = dist.gather((state.members.diverged, state.members.diverged_step))
            dt = time.time() - t
            train_s += dt
            metrics["perf/env_steps_per_s"] = np.full(len(members), sum(len(r["updates"]) for r in rows)
                                                      * cfg.num_envs / dt)
            metrics["perf/updates_per_s"] = metrics["updates"] / dt
            metrics["time"] = np.full(len(members), time.time() - t0)
            metrics["diverged"] = (diverged > 0).astype(float)
            writer.write("train", step, dist.rows(metrics, owned))
            progress.update(step, metrics)
            stop = dist.any_process(stopper.requested)  # every process stops after the same chunk
            if cfg.eval_every and (step >= next_eval or (step >= end_step and not stop)):
                te = time.time()
                eval_keys = np.asarray(jax.random.split(jax.random.fold_in(eval_key, step), len(members)))
                ev = dist.gather(evaluate(state.members.train, state.members.val_buffer, eval_keys))
                ev["time"] = np.full(len(members), time.time() - t0)
                eval_s += time.time() - te
                final_eval = dist.rows(ev, range(len(members)))
                writer.write("eval", step, dist.rows(ev, owned))
                progress.log_eval(step, ev)
                next_eval = _next_multiple(step, cfg.eval_every)
            newly = [k for k in np.flatnonzero(diverged > 0) if k not in reported]
            for k in newly:
                reported.add(k)
                if primary:
                    print(f"[opac2-jax] member {k} ({members[k]['label']}) diverged near step "
                          f"{int(diverged_step[k])}: {DIVERGENCE_REASONS[int(diverged[k])]}; "
                          "its last finite state is kept", file=sys.stderr, flush=True)
            stop_diverged = bool(newly) and not cfg.drop_diverged
            if checkpointer and (step >= next_ckpt or stop or step >= end_step or newly):
                checkpointer.save(state, {"step": step})
                next_ckpt = _next_multiple(step, cfg.checkpoint_every)
            if stop_diverged:
                raise FloatingPointError(
                    f"member(s) {newly} diverged; checkpoint written at step {step}. Rerun with "
                    f"--resume {run_dir} --drop-diverged to continue with the healthy members")
    finally:
        stopper.close()
        progress.close()
        writer.close()
        _atomic_json(run_dir / ("timing.json" if primary else f"timing.process{dist.process_index()}.json"), {
            "compile_s": compile_s, "train_s": train_s, "eval_s": eval_s, "steps": step,
            "env_steps_per_s": (step - (resumed_from or 0)) * 1.0 / max(train_s, 1e-9),
            "device": str(jax.devices()[0]),
        })
        if checkpointer:
            checkpointer.close()
    if primary and stop:
        print(f"[opac2-jax] stopped at step {step}. Resume with: python train.py --resume {run_dir}", flush=True)
    elif primary:
        print_summary(members, final_eval, run_dir, compile_s, train_s, step)
    return run_dir


class CallSizer:
    """How many iterations the next call of the chunk program runs: about CALL_SECONDS of device time.

    The first call runs one iteration, so the first progress arrives after seconds whatever the
    device; later calls scale by the last call's time per iteration, within 1..`most`. Only the
    count changes (a program argument), never the program."""

    CALL_SECONDS = 5.0

    def __init__(self, most: int):
        self.most = most
        self._per_iteration: float | None = None

    def next(self, left: int) -> int:
        if self._per_iteration is None:
            return 1
        return max(1, min(left, self.most, int(self.CALL_SECONDS / max(self._per_iteration, 1e-6))))

    def record(self, count: int, seconds: float) -> None:
        self._per_iteration = seconds / count


def _next_multiple(step: int, every: int) -> int:
    return (step // every + 1) * every if every else math.inf


def _atomic_json(path: pathlib.Path, obj: Any) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    os.replace(tmp, path)


def _versions() -> dict[str, str]:
    import importlib.metadata as md
    out = {}
    for p in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            pass
    return out


def compile_programs(trainer: Any, evaluator: Any, state: Any, eval_keys: np.ndarray, mesh: Any, with_eval: bool):
    """Compile the training chunk and the evaluation side by side, before the first chunk runs.

    XLA compiles outside the GIL, so two threads overlap the two compiles (on the GPU runs of
    results/README.md the evaluation alone took over a minute to compile, inside the first eval).
    Returns (chunk, evaluate); evaluate is None when evaluation is off."""
    from concurrent.futures import ThreadPoolExecutor

    from opac2_jax.sharding import iterations_program

    with ThreadPoolExecutor(max_workers=2) as pool:
        program = iterations_program(trainer, state, mesh)
        chunk = pool.submit(lambda: program.lower(state, np.int32(0)).compile())
        evaluate = pool.submit(lambda: evaluator.evaluate.lower(
            state.members.train, state.members.val_buffer, eval_keys).compile()) if with_eval else None
        return chunk.result(), (evaluate.result() if evaluate is not None else None)


# ---------------------------------------------------------------------------------- console output
def print_config(record: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"opac2-jax: {record['algo']} on {record['env']}", show_header=False)
    for k, v in record["train_config"].items():
        table.add_row(k, str(v))
    for k, v in record["algo_config"].items():
        table.add_row(f"algo.{k}", str(v))
    table.add_row("members", "; ".join(f"{m['label']}" for m in record["members"]))
    for k, v in record["members"][0]["hparams"].items():
        vals = sorted({m["hparams"][k] for m in record["members"]}, key=lambda x: (x is None, x or 0.0))
        table.add_row(f"hparam.{k}", ", ".join("default" if x is None else f"{x:g}" for x in vals))
    table.add_row("device", record["device"])
    Console(stderr=False).print(table)


class _Progress:
    """A rich progress bar with env-steps/s, updates/s and ETA on a terminal, plain progress lines
    every PLAIN_EVERY_S seconds otherwise (a log file), plus one line per chunk."""

    PLAIN_EVERY_S = 30.0

    def __init__(self, total: int, start: int, enabled: bool, quiet: bool = False):
        self.enabled = enabled
        self.quiet = quiet  # processes other than 0 print nothing per chunk
        self.total = total
        self._bar = None
        self._start, self._t_start = start, time.time()
        self._t_plain = self._t_start
        if enabled and sys.stdout.isatty():
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
            self._bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                 TextColumn("{task.completed:,}/{task.total:,} steps"),
                                 TextColumn("{task.fields[sps]:,.0f} env-steps/s {task.fields[ups]:,.0f} upd/s"),
                                 TimeRemainingColumn())
            self._task = self._bar.add_task("training", total=total, completed=start, sps=0.0, ups=0.0)
            self._bar.start()

    def advance(self, step: int) -> None:
        """After every call of the chunk program: move the bar, or print a plain line when one is due."""
        if self._bar is not None:
            self._bar.update(self._task, completed=min(step, self.total))
            return
        now = time.time()
        if not self.enabled or self.quiet or now - self._t_plain < self.PLAIN_EVERY_S:
            return
        self._t_plain = now
        rate = (step - self._start) / max(now - self._t_start, 1e-9)
        eta = (self.total - step) / rate if rate > 0 else math.inf
        print(f"progress {step:>9,}/{self.total:,} steps ({100 * step / self.total:.1f}%)  {rate:,.0f} env-steps/s  "
              f"ETA {_duration(eta)}", flush=True)

    def _print(self, text: str) -> None:
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.console.print(text)
        else:
            print(text, flush=True)

    def update(self, step: int, m: dict[str, np.ndarray]) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=min(step, self.total), sps=float(m["perf/env_steps_per_s"][0]),
                             ups=float(np.sum(m["perf/updates_per_s"])))
        self._print(f"step {step:>9,}  " + "  ".join(
            f"{name} {_ms(m[f'train/episode_{name}'])}" for name in ("reward", "incentive", "cost")))

    def log_eval(self, step: int, ev: dict[str, np.ndarray]) -> None:
        self._print(f"eval {step:>9,}  reward {_ms(ev['eval/reward'])}  cost {_ms(ev['eval/cost'])}  "
                    f"det reward {_ms(ev['eval_det/reward'])}  Q error {_ms(ev['diag/q_error'])}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, sec = divmod(int(seconds), 60)
    return f"{m // 60}:{m % 60:02d}:{sec:02d}"


def _ms(x: np.ndarray) -> str:
    x = np.asarray(x, dtype=float)
    if np.all(np.isnan(x)):
        return "   n/a"
    return f"{np.nanmean(x):7.2f} ± {np.nanstd(x):5.2f}"


def print_summary(members, final_eval, run_dir, compile_s, train_s, step) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"done: {step:,} steps per member in {train_s:.0f} s (+{compile_s:.0f} s compile) -> {run_dir}")
    for col in ("member", "eval reward", "incentive", "cost", "goals", "Q error"):
        table.add_column(col)
    for m in members:
        ev = final_eval[m["index"]] if final_eval else {}
        table.add_row(m["label"], *(f"{ev.get(k, float('nan')):.2f}" for k in
                                    ("eval/reward", "eval/incentive", "eval/cost", "eval/goals", "diag/q_error")))
    Console().print(table)
