"""What `train.py` does: resolve the plan, build the run, loop over chunks, write the run folders."""

from __future__ import annotations

import math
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


def _records(plan: RunPlan, envs: list[Any], devices: int, processes: int, device: str,
             precision: str) -> list[dict[str, Any]]:
    """config.json of each task's run folder (with the physics engine of its env); a packed
    program's name their program folder."""
    out = []
    for task, env in zip(plan.tasks, envs):
        record = rundir.config_record(dict(task.flags), dict(task.physics), task.algo_config,
                                      [m.record() for m in task.members], devices=devices, processes=processes,
                                      device=device, matmul_precision=precision,
                                      engine=getattr(getattr(env, "engine", None), "name", None))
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
    from opac2_jax.training import compile_cache, cpu_pool, precision

    watchdog.enter("importing JAX and joining the devices")
    cpu_pool.ensure()  # before the CPU backend starts (several host devices would starve its pool)
    import jax

    try:
        cache = compile_cache.enable(plan.compile_cache)  # before the first compile, which fixes JAX's cache
    except compile_cache.CacheDirError as exc:
        raise ConfigError(str(exc))

    from opac2_jax.training import distributed as dist
    from opac2_jax.run import build

    dist.initialize(plan.distributed)  # before anything touches a device
    plan = plan_lib.for_backend(plan, jax.default_backend())  # --eval-mode auto decided for the device

    # Full fp32 outside the networks (the physics above all); the networks at --matmul-precision
    # (build.trainer), which the backend must honour. TF32 changes results run to run in the last bits
    # and compounds over millions of updates, so fp32 is the default.
    jax.config.update("jax_default_matmul_precision", "highest")
    try:
        precision.check(plan.matmul_precision)
    except precision.PrecisionError as exc:
        raise ConfigError(str(exc))
    from opac2_jax.training.checkpoint import CheckpointError, Checkpointer
    from opac2_jax.run.console import Progress, episode_end_step, print_config, print_summary
    from opac2_jax.run.evaluations import Evaluations, Rollouts, in_flight, trim_point
    from opac2_jax.training.eval_lanes import Programs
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
    lanes = plan.evaluation.lanes  # the evaluation episodes stepped inside the iterations
    evaluator = None if lanes or not plan.evaluation.every else build.evaluator(plan, trainer)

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
    meta: dict = {}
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

    records = _records(plan, envs, devices=1 if mesh is None else int(mesh.size), processes=dist.process_count(),
                       device=str(jax.devices()[0]), precision=precision.resolve(plan.matmul_precision))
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
    # Every run ends with an evaluation; a checkpoint may hold evaluations still in flight.
    will_eval = bool(every_eval) and (step < end_step or (lanes and bool(in_flight(state))))
    if resumed_from is not None and every_eval:
        if lanes:  # the records of the evaluations in flight are written again when they finish
            writer.trim_eval(trim_point(resumed_from, in_flight(state), not meta.get("eval_slots", True), every_eval))
        elif resumed_from % every_eval:
            writer.trim_eval(resumed_from - 1)  # the final evaluation of the stopped run, off the schedule of an uninterrupted one

    t_compile = time.time()
    eval_keys_like = np.asarray(jax.random.split(jax.random.PRNGKey(0), len(members)))
    programs = Programs(trainer.lanes, state, mesh) if will_eval and lanes else None
    watchdog.enter("compiling the chunk" + (" and the evaluation" if will_eval else ""))
    toy = all(t.env in TEST_ENVS for t in plan.tasks)
    if primary:
        print(f"[opac2-jax] compiling the chunk{' and the evaluation' if will_eval else ''}: this "
              f"{'takes a few seconds' if toy else _COMPILE_TIME}; compilation cache: {cache}", flush=True)
    chunk, evaluate = compile_programs(trainer, evaluator if not lanes else programs, state, eval_keys_like, mesh,
                                       with_eval=will_eval)
    compile_s = time.time() - t_compile
    print(f"[opac2-jax] chunk{' and evaluation' if will_eval else ''} compiled in {compile_s:.1f} s "
          f"({iters} iterations × {num_envs} envs × {len(members)} members)", flush=True)

    stopper.training(checkpoints=checkpointer is not None, last_checkpoint=resumed_from,
                     resume_hint=f"resume with: python train.py --resume {run_dir}")
    next_ckpt = _next_multiple(step, ckpt.every)
    train_s = 0.0
    progress = Progress(end_step, step, enabled=plan.progress and primary, quiet=not primary)
    evals: Evaluations | Rollouts | None = None
    if will_eval:
        shared = (plan.seed, len(members), owned, writer, progress, t0)
        evals = Evaluations(programs, *shared) if lanes else Rollouts(evaluate, *shared)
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
                if evals:  # those whose episodes ended in this call
                    state = evals.collect(state, step)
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
            if evals and step >= next_eval:  # with lanes, its episodes are played by the next iterations
                state = evals.start(state, step)
                next_eval = _next_multiple(step, every_eval)
            if evals and not lanes and step >= end_step and not stop:
                state = evals.finish(state, step)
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
        if evals and lanes and not stop:  # after the last checkpoint, which holds the evaluations in flight
            state = evals.finish(state, step)
    finally:
        progress.close()
        writer.close()
        timing = {"compile_s": compile_s, "train_s": train_s, "eval_s": evals.seconds if evals else 0.0,
                  "eval_mode": plan.evaluation.mode,
                  "eval_drain_steps": evals.drain_steps if isinstance(evals, Evaluations) else 0, "steps": step,
                  "env_steps_per_s": (step - (resumed_from or 0)) * 1.0 / max(train_s, 1e-9),
                  "device": str(jax.devices()[0]), "members": len(members)}  # of the whole program
        for folder in [t.run_dir for t in plan.tasks] + ([run_dir] if plan.packed else []):
            rundir.write_timing(folder, timing, process=dist.process_index())
        if checkpointer:
            checkpointer.close()
    if primary and stop:
        print(f"[opac2-jax] stopped at step {step}. Resume with: python train.py --resume {run_dir}", flush=True)
    elif primary:
        for task in plan.tasks:
            final_eval = evals.final if evals else None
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


def compile_programs(trainer: Any, evaluation: Any, state: Any, eval_keys: np.ndarray, mesh: Any, with_eval: bool):
    """Compile the training chunk and the evaluation programs side by side, before the first chunk runs.

    XLA compiles outside the GIL, so threads overlap the compiles (on the GPU runs of
    results/README.md the evaluation alone took over a minute to compile, inside the first eval).
    They are traced and lowered first, one after the other: tracing holds the GIL anyway, and
    traces interleaved by threads lower to programs that differ from run to run in how shared
    sub-functions are laid out, so the compilation cache would miss them.
    `evaluation` is an `Evaluator`/`PackedEvaluator` or the lanes' `eval_lanes.Programs`, which
    get their compiled start, collect and drain. Returns (chunk, evaluate); evaluate is the
    compiled evaluator (None for lanes, or when evaluation is off)."""
    from concurrent.futures import ThreadPoolExecutor

    from opac2_jax.training.eval_lanes import Programs
    from opac2_jax.training.sharding import iterations_program

    lowered = {"chunk": iterations_program(trainer, state, mesh).lower(state, np.int32(0))}
    if with_eval and isinstance(evaluation, Programs):
        lowered.update(evaluation.lowered(state, eval_keys))
    elif with_eval:
        lowered["evaluate"] = evaluation.evaluate.lower(state.members.train, state.members.val_buffer, eval_keys)
    with ThreadPoolExecutor(max_workers=len(lowered)) as pool:
        futures = {name: pool.submit(program.compile) for name, program in lowered.items()}
        compiled = {name: future.result() for name, future in futures.items()}
    if with_eval and isinstance(evaluation, Programs):
        evaluation.use(compiled)
    return compiled["chunk"], compiled.get("evaluate")
