"""The last two phases of a run: the host loop over chunks (records, evaluations, divergence,
checkpoints, stop signals) and the finish (timing.json, the summary), on the parts `launch.Launch`
built and compiled."""

from __future__ import annotations

import math
import pathlib
import sys
import time
import warnings
from typing import Any

import numpy as np

from opac2_jax.run import folder as rundir
from opac2_jax.training.write_failure import WriteFailed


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


def next_multiple(step: int, every: int) -> float:
    """The first multiple of `every` after `step` (never, for 0)."""
    return (step // every + 1) * every if every else math.inf


class HostLoop:
    """Chunks until the end step or a stop signal; `run` is the `launch.Launch` whose phases built
    the trainer, the state, the writers and the compiled programs."""

    def __init__(self, run: Any):
        from opac2_jax.run.console import Progress
        from opac2_jax.run.evaluations import Evaluations, Rollouts
        from opac2_jax.training import distributed as dist

        self.run, self.plan, self.state = run, run.plan, run.state
        self.step = int(run.state.step)
        self.train_s = 0.0
        self.stop = False
        plan = self.plan
        self.progress = Progress(plan.end_step, self.step, enabled=plan.progress and run.primary, quiet=not run.primary)
        self.evals: Evaluations | Rollouts | None = None
        if run.will_eval:
            shared = (plan.seed, len(plan.members), run.owned, run.writer, self.progress, run.t0)
            self.evals = Evaluations(run.programs, *shared) if run.lanes else Rollouts(run.evaluate, *shared)
        self.reported = {int(k) for k in np.flatnonzero(dist.gather(self.state.members.diverged) > 0)}
        self.next_eval = next_multiple(self.step, plan.evaluation.every)
        self.next_ckpt = next_multiple(self.step, plan.checkpoints.every)

    def train(self) -> pathlib.Path:
        """The loop, then the finish (on every way out); returns the program's folder."""
        run, plan = self.run, self.plan
        run.stopper.training(checkpoints=run.checkpointer is not None, last_checkpoint=run.resumed_from,
                             resume_hint=f"resume with: python train.py --resume {plan.run_dir}")
        sizer = CallSizer(plan.loop.chunk_iterations)
        run.watchdog.enter("the first chunk")
        try:
            while self.step < plan.end_step and not self.stop:
                t = time.time()
                self._write_window(self._window(sizer), t)
                self._after_window()
            if self.evals and run.lanes and not self.stop:  # after the last checkpoint, which holds the evaluations in flight
                self.state = self.evals.finish(self.state, self.step)
        finally:
            self._finish()
        self._summary()
        return plan.run_dir

    def _window(self, sizer: CallSizer) -> list[dict[str, np.ndarray]]:
        """Calls of the chunk program up to the next record (--chunk-steps); their per-iteration rows."""
        from opac2_jax.training import distributed as dist

        run, num_envs = self.run, self.plan.num_envs
        window_end = min(self.plan.end_step, next_multiple(self.step, self.plan.chunk_steps))
        rows = []
        while self.step < window_end:
            # Each process times its own calls; the program is collective, so all run the same count.
            count = dist.agreed_min(sizer.next((window_end - self.step) // num_envs))
            tc = time.time()
            self.state, per_iter = run.chunk(self.state, np.int32(count))
            per_iter = dist.gather(per_iter)  # an all-gather between processes under jax.distributed
            sizer.record(count, time.time() - tc)
            run.watchdog.finish()
            rows.append({k: v[:count] for k, v in per_iter.items()})
            self.step += count * num_envs
            self.progress.advance(self.step)
            if self.evals:  # those whose episodes ended in this call
                self.state = self.evals.collect(self.state, self.step)
        return rows

    def _write_window(self, rows: list[dict[str, np.ndarray]], t: float) -> None:
        """The training record of every member of the window that began at time `t`, and its progress line."""
        from opac2_jax.run.console import episode_end_step
        from opac2_jax.training import distributed as dist
        from opac2_jax.training.loop import summarize

        run, n, step = self.run, len(self.plan.members), self.step
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # nan-means of metrics with no finite value
            window_rows = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
            metrics = summarize(window_rows, xp=np)
        self.diverged, self.diverged_step = dist.gather((self.state.members.diverged, self.state.members.diverged_step))
        dt = time.time() - t
        self.train_s += dt
        metrics["perf/env_steps_per_s"] = np.full(n, sum(len(r["updates"]) for r in rows) * self.plan.num_envs / dt)
        metrics["perf/updates_per_s"] = metrics["updates"] / dt
        metrics["time"] = np.full(n, time.time() - run.t0)
        metrics["diverged"] = (self.diverged > 0).astype(float)
        run.writer.write("train", step, dist.rows(metrics, run.owned))
        self.progress.update(step, metrics, episode_end_step(window_rows["episodes"], step, self.plan.num_envs))
        self.stop = dist.any_process(run.stopper.requested)  # every process stops after the same chunk

    def _after_window(self) -> None:
        """Evaluations due, divergence reports, and a checkpoint where one is due (or the run stops)."""
        from opac2_jax.training.loop import DIVERGENCE_REASONS

        run, plan, step, evals = self.run, self.plan, self.step, self.evals
        if evals and step >= self.next_eval:  # with lanes, its episodes are played by the next iterations
            self.state = evals.start(self.state, step)
            self.next_eval = next_multiple(step, plan.evaluation.every)
        if evals and not run.lanes and step >= plan.end_step and not self.stop:
            self.state = evals.finish(self.state, step)
        newly = [k for k in np.flatnonzero(self.diverged > 0) if k not in self.reported]
        for k in newly:
            self.reported.add(k)
            if run.primary:
                m = plan.members[k]
                where = f"{m.task} " if plan.packed else ""
                print(f"[opac2-jax] member {k} ({where}{m.label}) diverged near step "
                      f"{int(self.diverged_step[k])}: {DIVERGENCE_REASONS[int(self.diverged[k])]}; "
                      "its last finite state is kept", file=sys.stderr, flush=True)
        if run.checkpointer and (step >= self.next_ckpt or self.stop or step >= plan.end_step or newly):
            run.checkpointer.save(self.state, {"step": step})
            run.stopper.checkpointed(step)
            self.next_ckpt = next_multiple(step, plan.checkpoints.every)
        if newly and not plan.drop_diverged:
            raise FloatingPointError(
                f"member(s) {newly} diverged; checkpoint written at step {step}. Rerun with "
                f"--resume {plan.run_dir} --drop-diverged to continue with the healthy members")

    def _finish(self) -> None:
        """Close the progress line and the writers, write timing.json, close the checkpointer; a
        failed write on its way out is the one to report, not timing.json's."""
        import jax

        from opac2_jax.run.evaluations import Evaluations
        from opac2_jax.training import distributed as dist

        failing = sys.exc_info()[1]
        run, plan, evals = self.run, self.plan, self.evals
        self.progress.close()
        run.writer.close()
        timing = {"compile_s": run.compile_s, "train_s": self.train_s, "eval_s": evals.seconds if evals else 0.0,
                  "eval_mode": plan.evaluation.mode,
                  "eval_drain_steps": evals.drain_steps if isinstance(evals, Evaluations) else 0, "steps": self.step,
                  "env_steps_per_s": (self.step - (run.resumed_from or 0)) * 1.0 / max(self.train_s, 1e-9),
                  "device": str(jax.devices()[0]), "members": len(plan.members)}  # of the whole program
        try:
            for folder in [t.run_dir for t in plan.tasks] + ([plan.run_dir] if plan.packed else []):
                rundir.write_timing(folder, timing, process=dist.process_index())
        except WriteFailed:
            if not isinstance(failing, WriteFailed):
                raise
        if run.checkpointer:
            run.checkpointer.close()

    def _summary(self) -> None:
        """The closing lines: how to resume a stopped run, else each task's summary table."""
        from opac2_jax.run.console import print_summary

        run, plan = self.run, self.plan
        if run.primary and self.stop:
            print(f"[opac2-jax] stopped at step {self.step}. Resume with: python train.py --resume {plan.run_dir}",
                  flush=True)
        elif run.primary:
            final_eval = self.evals.final if self.evals else None
            for task in plan.tasks:
                rows = None if final_eval is None else [final_eval[m.index] for m in task.members]
                print_summary([m.record() for m in task.members], rows, task.run_dir, run.compile_s, self.train_s,
                              self.step)
