"""What `train.py` does: resolve the plan, build the run, loop over chunks, write the run folders."""

from __future__ import annotations

import pathlib
import shutil
import sys
import time
import warnings
from typing import Any, Callable

import numpy as np

from opac2_jax.run import folder as rundir
from opac2_jax.run import plan as plan_lib
from opac2_jax.run.flags import TEST_ENVS, ConfigError, TrainConfig
from opac2_jax.run.plan import RunPlan
from opac2_jax.run.signals import StopSignals
from opac2_jax.run.watchdog import Watchdog

# What the compile announcement says of a Safety Gym task: on a CPU XLA's own "Very slow compile?"
# notice (logged as an error, with no flag to turn it off) comes 2 minutes into it.
_COMPILE_TIME = ("usually takes 1-5 minutes on a CPU, about a minute on a GPU (XLA may print \"Very slow compile?\" "
                 "meanwhile: a notice, not an error)")


def prepare_folders(plan: RunPlan) -> None:
    """Create (or, with --overwrite, empty) the program's folder and its tasks' folders; ConfigError
    where the folder cannot be written."""
    run_dir = plan.run_dir
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"--out {run_dir} is not writable: {exc.strerror or exc}")
    if not plan.resume and plan.overwrite:
        for child in run_dir.iterdir():
            shutil.rmtree(child) if child.is_dir() else child.unlink()
    for task in plan.tasks:
        task.run_dir.mkdir(parents=True, exist_ok=True)


# ---------------------------------------------------------------------------------- the run
def run(cli: TrainConfig) -> pathlib.Path:
    """Train; returns the program's folder (the run folder of a single task). Raises ConfigError for
    bad input before writing anything.

    Stop signals are answered from the first line on (`opac2_jax.run.signals`): during start-up by
    ending the process at once, while training by stopping after the current chunk."""
    stopper = StopSignals()
    try:
        plan = plan_lib.resolve(cli)
        watchdog = Watchdog(plan.first_chunk_timeout)  # stopped on every way out, so it never outlives the run
        try:
            return _run(plan, watchdog, stopper)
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


def _records(plan: RunPlan, devices: int, processes: int, device: str, precision: str) -> list[dict[str, Any]]:
    """config.json of each task's run folder; a packed program's name their program folder."""
    out = []
    for task in plan.tasks:
        record = rundir.config_record(dict(task.flags), dict(task.physics), task.algo_config,
                                      [m.record() for m in task.members], devices=devices, processes=processes,
                                      device=device, matmul_precision=precision)
        if plan.packed:
            record["program"] = ".."
        out.append(record)
    return out


def _program_record(plan: RunPlan) -> dict[str, Any]:
    return {"train_config": dict(plan.flags),
            "tasks": [{"env": t.env, "dir": t.run_dir.name, "members": [t.members[0].index, len(t.members)]}
                      for t in plan.tasks]}


def _run(plan: RunPlan, watchdog: Watchdog, stopper: StopSignals) -> pathlib.Path:
    """The run itself; `watchdog` learns each phase that could stall before the first chunk ends."""
    from opac2_jax.training import cpu_pool

    watchdog.enter("importing JAX and joining the devices")
    cpu_pool.ensure()  # before the CPU backend starts (several host devices would starve its pool)
    import jax

    from opac2_jax.training import distributed as dist
    from opac2_jax.run import build

    dist.initialize(plan.distributed)  # before anything touches a device

    # TF32 matmuls (XLA's "default" on Ampere and newer GPUs) change results run to run in the last
    # bits and compound over millions of updates; the default here is full fp32.
    jax.config.update("jax_default_matmul_precision", plan.matmul_precision)
    from opac2_jax.training.checkpoint import CheckpointError, Checkpointer
    from opac2_jax.run.console import Progress, episode_end_step, print_config, print_summary
    from opac2_jax.training.evaluation import Evaluator
    from opac2_jax.training.loop import DIVERGENCE_REASONS, summarize

    watchdog.enter("building the env")
    envs = build.task_envs(plan)
    members = plan.members
    run_dir = plan.run_dir
    # Every process checks the directory (a shared filesystem), so bad input fails everywhere at once;
    # then process 0 alone creates or clears it while the others wait.
    if dist.process_count() > 1 and plan.flags["out"] is None:
        raise ConfigError("--out is required under jax.distributed (every process must name the same directory)")
    watchdog.enter("the other processes (run directory)")
    dist.barrier("run directory checked")
    if dist.is_primary():
        created = not run_dir.exists()
        prepare_folders(plan)
        if not plan.resume:
            stopper.on_startup_stop(_startup_cleanup(run_dir, created))
    dist.barrier("run directory ready")

    iters = plan.loop.chunk_iterations
    trainer = build.trainer(plan, envs)
    algo = trainer.algo
    evaluator = Evaluator(envs[0] if not plan.packed else envs, algo, plan.evaluation.episodes,
                          plan.evaluation.q_error_horizon, plan.evaluation.batch_size,
                          **({} if not plan.packed else {"members_per_task": [len(t.members) for t in plan.tasks]}))

    t0 = time.time()
    from opac2_jax.training.sharding import init_state, make_mesh

    mesh = make_mesh(plan.devices, len(members))
    watchdog.enter(f"the initial state (Trainer.init on {1 if mesh is None else mesh.size} device(s))")
    keys, stacked = build.init_inputs([m.seed for m in members], build.member_hparams(algo, members))
    state = init_state(trainer, keys, stacked, mesh)
    jax.block_until_ready(state)
    owned = dist.owned_members(mesh, len(members))  # the members whose metrics this process writes
    ckpt = plan.checkpoints
    checkpointer = Checkpointer(run_dir, ckpt.keep, ckpt.buffers) if ckpt.every else None
    resumed_from = None
    if plan.resume:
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
    elif not ckpt.buffers:
        print("[opac2-jax] warning: --no-buffer-checkpoint: a resume from these checkpoints will not be exact.",
              file=sys.stderr)

    records = _records(plan, devices=1 if mesh is None else int(mesh.size), processes=dist.process_count(),
                       device=str(jax.devices()[0]), precision=jax.config.jax_default_matmul_precision)
    primary = dist.is_primary()
    if resumed_from is None and primary:
        if plan.packed:
            rundir.write_program(run_dir, _program_record(plan))
        for task, record in zip(plan.tasks, records):
            rundir.write_config(task.run_dir, record)
    if primary:
        for task, record in zip(plan.tasks, records):
            print_config(record, task.run_dir)

    writer = rundir.ProgramWriter([(t.run_dir, [(m.index, m.local) for m in t.members]) for t in plan.tasks],
                                  owned, tensorboard=plan.tensorboard, process=dist.process_index())
    if resumed_from is not None:
        try:
            writer.trim(resumed_from)
        except rundir.RunDirError as exc:
            raise ConfigError(f"--resume: {exc}")

    num_envs = plan.num_envs
    window = plan.chunk_steps  # env steps per member between two records (--chunk-steps)
    step = int(state.step)
    end_step = plan.end_step  # --total-steps rounded up to whole iterations
    every_eval = plan.evaluation.every
    if primary:
        for note in (plan.notes if resumed_from is None else plan.notes_at(step)):
            print(f"[opac2-jax] {note}", flush=True)
    next_eval = _next_multiple(step, every_eval)
    will_eval = bool(every_eval) and step < end_step  # every run ends with an evaluation
    if resumed_from is not None and every_eval and resumed_from % every_eval:
        writer.trim_eval(resumed_from - 1)  # the final evaluation of the stopped run, off the schedule of an uninterrupted one

    t_compile = time.time()
    eval_key = jax.random.PRNGKey(plan.seed + 1_000_003)
    eval_keys_like = np.asarray(jax.random.split(eval_key, len(members)))
    watchdog.enter("compiling the chunk" + (" and the evaluation" if will_eval else ""))
    toy = all(t.env in TEST_ENVS for t in plan.tasks)
    if primary:
        print(f"[opac2-jax] compiling the chunk{' and the evaluation' if will_eval else ''}: this "
              f"{'takes a few seconds' if toy else _COMPILE_TIME}", flush=True)
    chunk, evaluate = compile_programs(trainer, evaluator, state, eval_keys_like, mesh, with_eval=will_eval)
    compile_s = time.time() - t_compile
    print(f"[opac2-jax] chunk{' and evaluation' if will_eval else ''} compiled in {compile_s:.1f} s "
          f"({iters} iterations × {num_envs} envs × {len(members)} members)", flush=True)

    stopper.training(checkpoints=checkpointer is not None, last_checkpoint=resumed_from,
                     resume_hint=f"resume with: python train.py --resume {run_dir}")
    next_ckpt = _next_multiple(step, ckpt.every)
    train_s = 0.0
    eval_s = 0.0
    progress = Progress(end_step, step, enabled=plan.progress and primary, quiet=not primary)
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
                count = dist.agreed_min(sizer.next((window_end - step) // num_envs))
                tc = time.time()
                state, per_iter = chunk(state, np.int32(count))
                per_iter = dist.gather(per_iter)  # an all-gather between processes under jax.distributed
                sizer.record(count, time.time() - tc)
                watchdog.finish()
                rows.append({k: v[:count] for k, v in per_iter.items()})
                step += count * num_envs
                progress.advance(step)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # nan-means of metrics with no finite value
                window_rows = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
                metrics = summarize(window_rows, xp=np)
            diverged, diverged_step = dist.gather((state.members.diverged, state.members.diverged_step))
            dt = time.time() - t
            train_s += dt
            metrics["perf/env_steps_per_s"] = np.full(len(members), sum(len(r["updates"]) for r in rows)
                                                      * num_envs / dt)
            metrics["perf/updates_per_s"] = metrics["updates"] / dt
            metrics["time"] = np.full(len(members), time.time() - t0)
            metrics["diverged"] = (diverged > 0).astype(float)
            writer.write("train", step, dist.rows(metrics, owned))
            progress.update(step, metrics, episode_end_step(window_rows["episodes"], step, num_envs))
            stop = dist.any_process(stopper.requested)  # every process stops after the same chunk
            if every_eval and (step >= next_eval or (step >= end_step and not stop)):
                te = time.time()
                eval_keys = np.asarray(jax.random.split(jax.random.fold_in(eval_key, step), len(members)))
                ev = dist.gather(evaluate(state.members.train, state.members.val_buffer, eval_keys))
                ev["time"] = np.full(len(members), time.time() - t0)
                eval_s += time.time() - te
                final_eval = dist.rows(ev, range(len(members)))
                writer.write("eval", step, dist.rows(ev, owned))
                progress.log_eval(step, ev)
                next_eval = _next_multiple(step, every_eval)
            newly = [k for k in np.flatnonzero(diverged > 0) if k not in reported]
            for k in newly:
                reported.add(k)
                if primary:
                    m = members[k]
                    where = f"{m.task} " if plan.packed else ""
                    print(f"[opac2-jax] member {k} ({where}{m.label}) diverged near step "
                          f"{int(diverged_step[k])}: {DIVERGENCE_REASONS[int(diverged[k])]}; "
                          "its last finite state is kept", file=sys.stderr, flush=True)
            stop_diverged = bool(newly) and not plan.drop_diverged
            if checkpointer and (step >= next_ckpt or stop or step >= end_step or newly):
                checkpointer.save(state, {"step": step})
                stopper.checkpointed(step)
                next_ckpt = _next_multiple(step, ckpt.every)
            if stop_diverged:
                raise FloatingPointError(
                    f"member(s) {newly} diverged; checkpoint written at step {step}. Rerun with "
                    f"--resume {run_dir} --drop-diverged to continue with the healthy members")
    finally:
        progress.close()
        writer.close()
        timing = {"compile_s": compile_s, "train_s": train_s, "eval_s": eval_s, "steps": step,
                  "env_steps_per_s": (step - (resumed_from or 0)) * 1.0 / max(train_s, 1e-9),
                  "device": str(jax.devices()[0])}
        for folder in [t.run_dir for t in plan.tasks] + ([run_dir] if plan.packed else []):
            rundir.write_timing(folder, timing, process=dist.process_index())
        if checkpointer:
            checkpointer.close()
    if primary and stop:
        print(f"[opac2-jax] stopped at step {step}. Resume with: python train.py --resume {run_dir}", flush=True)
    elif primary:
        for task in plan.tasks:
            rows_ = None if final_eval is None else [final_eval[m.index] for m in task.members]
            print_summary([m.record() for m in task.members], rows_, task.run_dir, compile_s, train_s, step)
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
