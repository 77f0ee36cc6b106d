"""What `train.py` does: resolve the config, build the run, loop over chunks, write the run directory."""

from __future__ import annotations

import dataclasses
import math
import pathlib
import shutil
import sys
import time
import warnings
from typing import Any, Callable

import numpy as np

from opac2_jax.run import flags as cfg_lib
from opac2_jax.run import folder as rundir
from opac2_jax.run.flags import ConfigError, TrainConfig, config_from_json, config_to_json
from opac2_jax.run.signals import StopSignals
from opac2_jax.run.watchdog import Watchdog

# What the compile announcement says of a Safety Gym task: on a CPU XLA's own "Very slow compile?"
# notice (logged as an error, with no flag to turn it off) comes 2 minutes into it.
_COMPILE_TIME = ("usually takes 1-5 minutes on a CPU, about a minute on a GPU (XLA may print \"Very slow compile?\" "
                 "meanwhile: a notice, not an error)")

# Settings that may differ between a run and its resume.
RESUMABLE = {"resume", "progress", "tensorboard", "total_steps", "out", "overwrite", "drop_diverged", "devices",
             "distributed", "first_chunk_timeout", "compile_cache"}


# ---------------------------------------------------------------------------------- config & run directory
def resolve_resume(cli: TrainConfig) -> TrainConfig:
    """The saved config of RUN_DIR, with only the settings that may change taken from the command line."""
    run_dir = cli.resume
    try:
        saved = config_from_json(rundir.read_config(run_dir)["train_config"])
    except rundir.RunDirError as exc:
        raise ConfigError(f"--resume: {exc}")
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"--resume {run_dir}: config.json is unreadable ({type(exc).__name__})")
    default = TrainConfig()
    for f in {f.name for f in dataclasses.fields(TrainConfig)} - RESUMABLE:
        given, kept = getattr(cli, f), getattr(saved, f)
        if given != getattr(default, f) and given != kept:
            raise ConfigError(f"--{f.replace('_', '-')}={given} conflicts with the saved run's value {kept}")
    return dataclasses.replace(saved, resume=run_dir, out=run_dir, overwrite=False, progress=cli.progress,
                               tensorboard=cli.tensorboard, drop_diverged=cli.drop_diverged,
                               first_chunk_timeout=cli.first_chunk_timeout, compile_cache=cli.compile_cache,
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
        if not rundir.is_run_dir(run_dir):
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


def checked_config(cli: TrainConfig) -> tuple[TrainConfig, dict[str, Any]]:
    """The config a command line runs (the saved one for --resume) and its --physics options, every
    value within its domain; ConfigError before anything is built or written."""
    if cli.resume is not None:
        cfg_lib.check_domains(cli)  # the command line's own values, before the resume merges them
    cfg = resolve_resume(cli) if cli.resume is not None else cli
    cfg_lib.validate(cfg)  # checks the domains of what runs
    return cfg, cfg_lib.physics_options(cfg.physics)


# ---------------------------------------------------------------------------------- the run
def run(cfg: TrainConfig) -> pathlib.Path:
    """Train; returns the run directory. Raises ConfigError for bad input before writing anything.

    Stop signals are answered from the first line on (`opac2_jax.run.signals`): during start-up by
    ending the process at once, while training by stopping after the current chunk."""
    stopper = StopSignals()
    try:
        cfg, physics = checked_config(cfg)
        watchdog = Watchdog(cfg.first_chunk_timeout)  # stopped on every way out, so it never outlives the run
        try:
            return _run(cfg, physics, watchdog, stopper)
        finally:
            watchdog.finish()
    finally:
        stopper.close()


def _startup_cleanup(run_dir: pathlib.Path, created: bool) -> Callable[[], str]:
    """What a signal during a fresh run's start-up does to its directory: it holds no checkpoint, so
    it goes (the directory itself only where this run created it)."""
    def cleanup() -> str:
        if created:
            shutil.rmtree(run_dir, ignore_errors=True)
            return f"; {run_dir} removed"
        for child in list(run_dir.iterdir()):
            shutil.rmtree(child, ignore_errors=True) if child.is_dir() else child.unlink(missing_ok=True)
        return f"; {run_dir} emptied"
    return cleanup


def _run(cfg: TrainConfig, physics: dict[str, Any], watchdog: Watchdog, stopper: StopSignals) -> pathlib.Path:
    """The run itself; `watchdog` learns each phase that could stall before the first chunk ends."""
    from opac2_jax.training import compile_cache, cpu_pool, precision

    watchdog.enter("importing JAX and joining the devices")
    cpu_pool.ensure()  # before the CPU backend starts (several host devices would starve its pool)
    import jax

    try:
        cache = compile_cache.enable(cfg.compile_cache)  # before the first compile, which fixes JAX's cache
    except compile_cache.CacheDirError as exc:
        raise ConfigError(str(exc))

    from opac2_jax.training import distributed as dist
    from opac2_jax.run import build as setup

    dist.initialize(cfg.distributed)  # before anything touches a device

    # Full fp32 outside the networks (the physics above all); the networks at --matmul-precision, which
    # the backend must honour. TF32 changes results run to run in the last bits and compounds over
    # millions of updates, so fp32 is the default.
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        precision.check(cfg.matmul_precision)
    except precision.PrecisionError as exc:
        raise ConfigError(str(exc))
    from opac2_jax.training.checkpoint import CheckpointError, Checkpointer
    from opac2_jax.run.console import Progress, print_config, print_summary
    from opac2_jax.training.evaluation import Evaluator
    from opac2_jax.training.loop import DIVERGENCE_REASONS, Trainer, summarize

    watchdog.enter("building the env")
    algo, algo_config, members, hparams = setup.build_algorithm(cfg)
    algo = precision.learner_at(algo, cfg.matmul_precision)
    env = setup.make_env(cfg.env, physics, setup.worlds_per_call(cfg, len(members)))
    if cfg.resume is not None:
        run_dir = cfg.resume
        if not rundir.checkpoints_dir(run_dir).exists():
            raise ConfigError(f"--resume {run_dir}: no checkpoints directory")
    # Every process checks the directory (a shared filesystem), so bad input fails everywhere at once;
    # then process 0 alone creates or clears it while the others wait.
    if dist.process_count() > 1 and cfg.out is None:
        raise ConfigError("--out is required under jax.distributed (every process must name the same directory)")
    run_dir = prepare_run_dir(cfg, modify=False)
    watchdog.enter("the other processes (run directory)")
    dist.barrier("run directory checked")
    if dist.is_primary():
        created = not run_dir.exists()
        prepare_run_dir(dataclasses.replace(cfg, out=run_dir))  # the name chosen above, once
        if cfg.resume is None:
            stopper.on_startup_stop(_startup_cleanup(run_dir, created))
    dist.barrier("run directory ready")

    spec = setup.loop_spec(cfg)
    iters = spec.chunk_iterations
    trainer = Trainer(env, algo, algo_config, spec)
    evaluator = Evaluator(env, algo, cfg.eval_episodes, cfg.q_error_horizon, cfg.batch_size)

    keys, stacked = setup.init_inputs(members, hparams)
    t0 = time.time()
    from opac2_jax.training.sharding import init_state, make_mesh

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
            checkpointer.close()  # an open manager's background loop would outlive the refused resume
            raise ConfigError(str(exc))
        resumed_from = int(state.step)
        if not meta.get("buffers", True):
            print("[opac2-jax] warning: this checkpoint holds no replay buffers; the resumed run is not exact.",
                  file=sys.stderr)
    elif not cfg.buffer_checkpoint:
        print("[opac2-jax] warning: --no-buffer-checkpoint: a resume from these checkpoints will not be exact.",
              file=sys.stderr)

    config_record = rundir.config_record(
        config_to_json(dataclasses.replace(cfg, resume=None)), physics, algo_config, members,
        devices=1 if mesh is None else int(mesh.size), processes=dist.process_count(),
        device=str(jax.devices()[0]), matmul_precision=precision.resolve(cfg.matmul_precision),
        engine=getattr(getattr(env, "engine", None), "name", None))
    primary = dist.is_primary()
    if resumed_from is None and primary:
        rundir.write_config(run_dir, config_record)
    if primary:
        print_config(config_record, run_dir)

    writer = rundir.RunWriter(run_dir, owned, tensorboard=cfg.tensorboard, process=dist.process_index())
    if resumed_from is not None:
        try:
            writer.trim(resumed_from)
        except rundir.RunDirError as exc:
            raise ConfigError(f"--resume: {exc}")

    window = iters * cfg.num_envs  # env steps per member between two records (--chunk-steps)
    step = int(state.step)
    end_step = cfg.end_step  # --total-steps rounded up to whole iterations
    if primary:
        for note in cfg_lib.adjustments(cfg, step):
            print(f"[opac2-jax] {note}", flush=True)
    next_eval = _next_multiple(step, cfg.eval_every)
    will_eval = bool(cfg.eval_every) and step < end_step  # every run ends with an evaluation
    if resumed_from is not None and cfg.eval_every and resumed_from % cfg.eval_every:
        for f in writer.eval:  # the final evaluation of the stopped run, off the schedule of an uninterrupted one
            f.trim(resumed_from - 1)

    t_compile = time.time()
    eval_key = jax.random.PRNGKey(cfg.seed + 1_000_003)
    eval_keys_like = np.asarray(jax.random.split(eval_key, len(members)))
    watchdog.enter("compiling the chunk" + (" and the evaluation" if will_eval else ""))
    if primary:
        print(f"[opac2-jax] compiling the chunk{' and the evaluation' if will_eval else ''}: this "
              f"{'takes a few seconds' if cfg.env in cfg_lib.TEST_ENVS else _COMPILE_TIME}; compilation cache: "
              f"{cache}", flush=True)
    chunk, evaluate = compile_programs(trainer, evaluator, state, eval_keys_like, mesh, with_eval=will_eval)
    compile_s = time.time() - t_compile
    print(f"[opac2-jax] chunk{' and evaluation' if will_eval else ''} compiled in {compile_s:.1f} s "
          f"({iters} iterations × {cfg.num_envs} envs × {len(members)} members)", flush=True)

    stopper.training(checkpoints=checkpointer is not None, last_checkpoint=resumed_from,
                     resume_hint=f"resume with: python train.py --resume {run_dir}")
    next_ckpt = _next_multiple(step, cfg.checkpoint_every)
    train_s = 0.0
    eval_s = 0.0
    progress = Progress(end_step, step, enabled=cfg.progress and primary, quiet=not primary)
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
                # Each process times its own calls; the program is collective, so all run the same count.
                count = dist.agreed_min(sizer.next((window_end - step) // cfg.num_envs))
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
                stopper.checkpointed(step)
                next_ckpt = _next_multiple(step, cfg.checkpoint_every)
            if stop_diverged:
                raise FloatingPointError(
                    f"member(s) {newly} diverged; checkpoint written at step {step}. Rerun with "
                    f"--resume {run_dir} --drop-diverged to continue with the healthy members")
    finally:
        progress.close()
        writer.close()
        rundir.write_timing(run_dir, {
            "compile_s": compile_s, "train_s": train_s, "eval_s": eval_s, "steps": step,
            "env_steps_per_s": (step - (resumed_from or 0)) * 1.0 / max(train_s, 1e-9),
            "device": str(jax.devices()[0]),
        }, process=dist.process_index())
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


def compile_programs(trainer: Any, evaluator: Any, state: Any, eval_keys: np.ndarray, mesh: Any, with_eval: bool):
    """Compile the training chunk and the evaluation side by side, before the first chunk runs.

    XLA compiles outside the GIL, so two threads overlap the two compiles (on the GPU runs of
    results/README.md the evaluation alone took over a minute to compile, inside the first eval).
    The two are traced and lowered first, one after the other: tracing holds the GIL anyway, and
    two traces interleaved by threads lower to programs that differ from run to run in how shared
    sub-functions are laid out, so the compilation cache would miss them.
    Returns (chunk, evaluate); evaluate is None when evaluation is off."""
    from concurrent.futures import ThreadPoolExecutor

    from opac2_jax.training.sharding import iterations_program

    lowered = [iterations_program(trainer, state, mesh).lower(state, np.int32(0))]
    if with_eval:
        lowered.append(evaluator.evaluate.lower(state.members.train, state.members.val_buffer, eval_keys))
    with ThreadPoolExecutor(max_workers=2) as pool:
        compiled = [pool.submit(program.compile) for program in lowered]
        return compiled[0].result(), (compiled[1].result() if with_eval else None)
