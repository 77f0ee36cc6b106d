"""What `train.py` does, as the phases of one driver: check the flags, claim the folders, resolve
the plan (`run`), then start JAX, build, prepare the folders, make the initial state, write the
records, compile (`Launch`), train and finish (`opac2_jax.run.host_loop`)."""

from __future__ import annotations

import pathlib
import shutil
import sys
import time
from typing import Any, Callable

import numpy as np

from opac2_jax.run import checks, preflight
from opac2_jax.run import folder as rundir
from opac2_jax.run import plan as plan_lib
from opac2_jax.run.flags import TEST_ENVS, ConfigError, TrainConfig
from opac2_jax.run.host_loop import CallSizer, HostLoop  # noqa: F401  (CallSizer: its old home too)
from opac2_jax.run.plan import RunPlan
from opac2_jax.run.signals import StopSignals
from opac2_jax.run.watchdog import Watchdog
from opac2_jax.training.write_failure import WriteFailed

# What the compile announcement says of a Safety Gym task: on a CPU XLA's own "Very slow compile?"
# notice (logged as an error, with no flag to turn it off) comes 2 minutes into it.
_COMPILE_TIME = ("usually takes 1-5 minutes on a CPU, 1-3 minutes on a GPU from an empty cache (an H200 measured "
                 "62-169 s) and 15-50 s from the cache (XLA may print \"Very slow compile?\" meanwhile: a notice, not an error)")


def prepare_folders(plan: RunPlan) -> None:
    """Create (or, with --overwrite, empty) the program's folder and its tasks' folders, the writers'
    lock files kept; ConfigError where the folder cannot be written."""
    run_dir = plan.run_dir
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"--out {run_dir} is not writable: {exc.strerror or exc}")
    if not plan.resume and plan.overwrite:
        rundir.clear(run_dir)
    for task in plan.tasks:
        task.run_dir.mkdir(parents=True, exist_ok=True)


# ---------------------------------------------------------------------------------- the run
def run(cli: TrainConfig) -> pathlib.Path:
    """Train; returns the program's folder (the run folder of a single task). Raises ConfigError for
    bad input before writing anything, WriteFailed (naming the last complete checkpoint) where a
    write into the run folders fails.

    The flags are checked and the folders locked first, before JAX is imported (`checks.command_line`,
    `preflight.claim_folders`), and stay locked to the end. Stop signals are answered from the first
    line on (`opac2_jax.run.signals`): during start-up by ending the process at once, while training
    by stopping after the current chunk."""
    stopper = StopSignals()
    claim = None
    try:
        cfg = checks.command_line(cli)  # domains and plain contradictions; --resume's saved flags
        claim = preflight.claim_folders(cfg)
        plan = plan_lib.resolve_checked(cfg, checks.against_registries(cfg), claim.run_dir)
        watchdog = Watchdog(plan.first_chunk_timeout)  # stopped on every way out, so it never outlives the run
        try:
            return Launch(plan, claim, stopper, watchdog).run()
        finally:
            watchdog.finish()
    except ConfigError:
        if claim is not None:
            claim.refused()
        raise
    except (WriteFailed, OSError) as exc:
        raise _write_failure(exc, claim)
    finally:
        if claim is not None:
            claim.release()
        stopper.close()


def _write_failure(exc: OSError | WriteFailed, claim: preflight.Claim | None) -> BaseException:
    """A failed write inside the claimed folders as a WriteFailed that names the last complete
    checkpoint; any other OSError as it is."""
    if claim is None or (isinstance(exc, OSError) and not claim.holds(exc.filename)):
        return exc
    if not isinstance(exc, WriteFailed):  # a write outside the run folder's own writers
        exc = WriteFailed("the run folder", getattr(exc, "filename", None) or claim.run_dir, exc)
    exc.advise(claim.run_dir, rundir.last_checkpoint(claim.run_dir))
    return exc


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


class Launch:
    """The run in the checked and locked folders of `claim`, phase by phase (`run`); each phase
    keeps what the later ones use as attributes, and `watchdog` learns each phase that could stall
    before the first chunk ends."""

    def __init__(self, plan: RunPlan, claim: preflight.Claim, stopper: StopSignals, watchdog: Watchdog):
        self.plan, self.claim, self.stopper, self.watchdog = plan, claim, stopper, watchdog
        self.resumed_from: int | None = None  # the checkpoint's step of a resumed run
        self.meta: dict = {}  # the restored checkpoint's meta

    def run(self) -> pathlib.Path:
        """Every phase in order; returns the program's folder."""
        self.start_jax()
        self.build()
        self.prepare_folders()
        self.initial_state()
        self.write_records()
        self.compile()
        return HostLoop(self).train()

    def start_jax(self) -> None:
        """Import JAX with the CPU pool sized, the compilation cache chosen and the processes
        joined, each before what fixes it; then the settings that depend on the backend."""
        from opac2_jax.training import cpu_pool, precision

        self.watchdog.enter("importing JAX and joining the devices")
        cpu_pool.ensure()  # before the CPU backend starts (several host devices would starve its pool)
        import jax

        from envs_mjx import compile_cache
        from opac2_jax.training import distributed as dist

        try:
            self.cache = compile_cache.enable(self.plan.compile_cache)  # before the first compile
        except compile_cache.CacheDirError as exc:
            raise ConfigError(str(exc))
        dist.initialize(self.plan.distributed)  # before anything touches a device
        self.plan = plan_lib.for_backend(self.plan, jax.default_backend())  # --eval-mode auto decided for the device
        # Full fp32 outside the networks (the physics above all); the networks at --matmul-precision
        # (build.trainer), which the backend must honour. TF32 changes results run to run in the last
        # bits and compounds over millions of updates, so fp32 is the default.
        jax.config.update("jax_default_matmul_precision", "highest")
        try:
            precision.check(self.plan.matmul_precision)
        except precision.PrecisionError as exc:
            raise ConfigError(str(exc))
        if dist.process_count() > 1 and self.plan.flags["out"] is None:
            raise ConfigError("--out is required under jax.distributed (every process must name the same directory)")

    def build(self) -> None:
        """The envs, the trainer (the learner at --matmul-precision) and, for separate evaluations,
        the evaluator: nothing written yet, so a refusal here leaves the folders as they were."""
        from opac2_jax.run import build

        self.watchdog.enter("building the env")
        plan = self.plan
        self.envs = build.task_envs(plan)
        self.trainer = build.trainer(plan, self.envs)
        self.lanes = plan.evaluation.lanes  # the evaluation episodes stepped inside the iterations
        self.evaluator = None if self.lanes or not plan.evaluation.every else build.evaluator(plan, self.trainer)

    def prepare_folders(self) -> None:
        """Every process checked and locked the folders (a shared filesystem) before JAX, so bad
        input fails everywhere at once; process 0 alone creates or clears them while the others wait."""
        from opac2_jax.training import distributed as dist

        self.claim.confirm(dist.process_index())
        self.watchdog.enter("the other processes (run directory)")
        dist.barrier("run directory checked")
        if dist.is_primary():
            prepare_folders(self.plan)
            if not self.plan.resume:
                self.stopper.on_startup_stop(_startup_cleanup(self.plan.run_dir, self.claim.created is not None))
        dist.barrier("run directory ready")

    def initial_state(self) -> None:
        """The members' initial state on the mesh, or the checkpoint's for --resume."""
        import jax

        from opac2_jax.run import build
        from opac2_jax.training import distributed as dist
        from opac2_jax.training.checkpoint import CheckpointError, Checkpointer
        from opac2_jax.training.sharding import init_state, make_mesh

        plan, members = self.plan, self.plan.members
        self.t0 = time.time()
        self.mesh = make_mesh(plan.devices, len(members))
        self.watchdog.enter(f"the initial state (Trainer.init on {1 if self.mesh is None else self.mesh.size} device(s))")
        keys, stacked = build.init_inputs([m.seed for m in members], build.member_hparams(self.trainer.algo, members))
        self.state = init_state(self.trainer, keys, stacked, self.mesh)
        jax.block_until_ready(self.state)
        self.owned = dist.owned_members(self.mesh, len(members))  # the members whose metrics this process writes
        ckpt = plan.checkpoints
        self.checkpointer = Checkpointer(plan.run_dir, ckpt.keep, ckpt.buffers, write_json=rundir.write_json) \
            if ckpt.every else None
        if plan.resume:
            self.watchdog.enter("restoring the checkpoint")
            try:
                self.state, self.meta = self.checkpointer.restore(self.state) if self.checkpointer else (None, None)
            except CheckpointError as exc:
                self.checkpointer.close()  # an open manager's background loop would outlive the refused resume
                raise ConfigError(str(exc))
            self.resumed_from = int(self.state.step)
            if not self.meta.get("buffers", True):
                print("[opac2-jax] warning: this checkpoint holds no replay buffers; the resumed run is not exact.",
                      file=sys.stderr)
        elif not ckpt.buffers:
            print("[opac2-jax] warning: --no-buffer-checkpoint: a resume from these checkpoints will not be exact.",
                  file=sys.stderr)

    def write_records(self) -> None:
        """config.json (program.json) of a fresh run, the config tables, the record writers (cut back
        to a resume's checkpoint) and the start-up notes."""
        import jax

        from opac2_jax.run.console import print_config
        from opac2_jax.run.evaluations import in_flight, trim_point
        from opac2_jax.training import distributed as dist
        from opac2_jax.training import precision

        plan, state, resumed = self.plan, self.state, self.resumed_from
        records = _records(plan, self.envs, devices=1 if self.mesh is None else int(self.mesh.size),
                           processes=dist.process_count(), device=str(jax.devices()[0]),
                           precision=precision.resolve(plan.matmul_precision))
        self.primary = dist.is_primary()
        if resumed is None and self.primary:
            if plan.packed:
                rundir.write_program(plan.run_dir, _program_record(plan))
            for task, record in zip(plan.tasks, records):
                rundir.write_config(task.run_dir, record, step=int(state.step))
        if self.primary:
            for task, record in zip(plan.tasks, records):
                print_config(record, task.run_dir)
        self.writer = rundir.ProgramWriter([(t.run_dir, [(m.index, m.local) for m in t.members]) for t in plan.tasks],
                                           self.owned, tensorboard=plan.tensorboard, process=dist.process_index())
        if resumed is not None:
            try:
                self.writer.trim(resumed)
            except rundir.RunDirError as exc:
                raise ConfigError(f"--resume: {exc}")
        step, every = int(state.step), plan.evaluation.every
        if self.primary:
            for note in (plan.notes if resumed is None else plan.notes_at(step)):
                print(f"[opac2-jax] {note}", flush=True)
        # Every run ends with an evaluation; a checkpoint may hold evaluations still in flight.
        self.will_eval = bool(every) and (step < plan.end_step or (self.lanes and bool(in_flight(state))))
        if resumed is not None and every:
            if self.lanes:  # the records of the evaluations in flight are written again when they finish
                self.writer.trim_eval(trim_point(resumed, in_flight(state), not self.meta.get("eval_slots", True),
                                                 every))
            elif resumed % every:
                self.writer.trim_eval(resumed - 1)  # the stopped run's final evaluation, off an uninterrupted one's schedule

    def compile(self) -> None:
        """The chunk program and the evaluation's, compiled before the first chunk runs."""
        import jax

        from opac2_jax.training.eval_lanes import Programs

        plan, members, with_eval = self.plan, self.plan.members, self.will_eval
        t_compile = time.time()
        eval_keys_like = np.asarray(jax.random.split(jax.random.PRNGKey(0), len(members)))
        self.programs = Programs(self.trainer.lanes, self.state, self.mesh) if with_eval and self.lanes else None
        both = " and the evaluation" if with_eval else ""
        self.watchdog.enter("compiling the chunk" + both)
        toy = all(t.env in TEST_ENVS for t in plan.tasks)
        if self.primary:
            print(f"[opac2-jax] compiling the chunk{both}: this {'takes a few seconds' if toy else _COMPILE_TIME}; "
                  f"compilation cache: {self.cache}", flush=True)
        evaluation = self.programs if self.lanes else self.evaluator
        self.chunk, self.evaluate = compile_programs(self.trainer, evaluation, self.state, eval_keys_like, self.mesh,
                                                     with_eval=with_eval)
        self.compile_s = time.time() - t_compile
        print(f"[opac2-jax] chunk{' and evaluation' if with_eval else ''} compiled in {self.compile_s:.1f} s "
              f"({plan.loop.chunk_iterations} iterations × {plan.num_envs} envs × {len(members)} members)", flush=True)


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
