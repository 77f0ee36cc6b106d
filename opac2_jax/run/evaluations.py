"""The host side of a run's evaluations: start one at each evaluation point, write each when it finishes.

Two forms with one interface (`start` at an evaluation point, `collect` after every call of the
iterations program, `finish` at the end of a run):

- `Evaluations` (--eval-mode lanes): an evaluation starts a slot (`opac2_jax.training.eval_lanes`)
  on the members' state at its step; the training iterations play its episodes, and the record,
  labelled with that step, is written once the episodes are over (episode_length iterations
  later), in step order. At the end of a run the evaluations still in flight are finished by the
  drain, which steps their episodes alone.
- `Rollouts` (--eval-mode separate): the jitted `Evaluator` plays the episodes at once, at the point.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from opac2_jax.training import distributed as dist


class _Records:
    """What both forms share: the members' evaluation keys and the writing of a record."""

    def __init__(self, seed: int, num_members: int, owned: list[int], writer: Any, progress: Any, t0: float):
        import jax

        self.key = jax.random.PRNGKey(seed + 1_000_003)
        self.num_members = num_members
        self.owned = owned
        self.writer = writer
        self.progress = progress
        self.t0 = t0
        self.final: list[dict] | None = None  # every member's last written evaluation
        self.last: int | None = None  # the step of the last one written
        self.seconds = 0.0  # host time spent on evaluations outside the iterations

    def keys(self, step: int) -> np.ndarray:
        """The members' evaluation keys at `step` (the same in both forms)."""
        import jax

        return np.asarray(jax.random.split(jax.random.fold_in(self.key, step), self.num_members))

    def write(self, label: int, ev: dict[str, np.ndarray], finished: int) -> None:
        """Write the evaluation of step `label` (all members' metrics), played by step `finished`."""
        ev = {**ev, "time": np.full(self.num_members, time.time() - self.t0)}
        self.final = dist.rows(ev, range(self.num_members))
        self.last = label
        self.writer.write("eval", label, dist.rows(ev, self.owned))
        self.progress.log_eval(label, ev, finished=finished)


class Rollouts(_Records):
    """--eval-mode separate: each evaluation is one call of the jitted `Evaluator` at its point."""

    def __init__(self, evaluate: Any, *args: Any):
        super().__init__(*args)
        self.evaluate = evaluate

    def collect(self, state: Any, step: int) -> Any:
        return state

    def start(self, state: Any, step: int) -> Any:
        t = time.time()
        ev = dist.gather(self.evaluate(state.members.train, state.members.val_buffer, self.keys(step)))
        self.seconds += time.time() - t
        self.write(step, ev, step)
        return state

    def finish(self, state: Any, step: int) -> Any:
        """The final evaluation at `step`, unless the one of `step` was just written."""
        return state if self.last == step else self.start(state, step)


class Evaluations(_Records):
    """Starts, collects and drains the evaluation slots of a run's state, and writes their records."""

    def __init__(self, programs: Any, *args: Any):
        super().__init__(*args)
        self.programs = programs
        self.length = programs.lanes.length
        self.drain_steps = 0  # steps the drains played

    @staticmethod
    def clock(state: Any) -> tuple[np.ndarray, np.ndarray]:
        """(label, count) of every slot."""
        return dist.gather((state.eval_clock.label, state.eval_clock.count))

    def collect(self, state: Any, step: int) -> Any:
        """Write the evaluations whose episodes are over (at the loop's `step`) and free their slots."""
        label, count = self.clock(state)
        if not np.any((label >= 0) & (count >= self.length)):
            return state
        clock, labels, metrics = self.programs.collect(state.members.evals, state.eval_clock)
        state = state.replace(eval_clock=clock)
        labels, metrics = dist.gather((labels, metrics))
        for s in sorted(np.flatnonzero(labels >= 0), key=lambda s: labels[s]):
            self.write(int(labels[s]), {k: v[:, s] for k, v in metrics.items()}, step)
        return state

    def start(self, state: Any, step: int) -> Any:
        """Start the evaluation of `step`; when every slot is busy, the oldest is first finished by the drain."""
        label, count = self.clock(state)
        if np.all(label >= 0):
            t = time.time()
            state = self._drain(state, step, int(self.length - count[np.argmin(label)]))
            self.seconds += time.time() - t
            label, _ = self.clock(state)
        slot = int(np.flatnonzero(label < 0)[0])
        m = state.members
        evals, clock = self.programs.start(m.evals, state.eval_clock, m.train, m.val_buffer, self.keys(step),
                                           np.int32(step), np.int32(slot))
        return state.replace(members=m.replace(evals=evals), eval_clock=clock)

    def finish(self, state: Any, step: int) -> Any:
        """The end of a run: its final evaluation at `step` (unless one started there), then the drain
        of every evaluation in flight, each written."""
        if step not in in_flight(state):
            state = self.start(state, step)
        t = time.time()
        label, count = self.clock(state)
        steps = int(max((self.length - c for x, c in zip(label, count) if x >= 0), default=0))
        state = self._drain(state, step, steps)
        self.seconds += time.time() - t
        return state

    def _drain(self, state: Any, step: int, steps: int) -> Any:
        self.drain_steps += steps
        evals, clock = self.programs.drain(state.members.evals, state.eval_clock, np.int32(steps))
        state = state.replace(members=state.members.replace(evals=evals), eval_clock=clock)
        return self.collect(state, step)


def in_flight(state: Any) -> list[int]:
    """The steps of the evaluations started and not yet written, oldest first."""
    return sorted(int(x) for x in Evaluations.clock(state)[0] if x >= 0)


def trim_point(resumed_from: int, in_flight: list[int], legacy: bool, eval_every: int) -> int:
    """The last eval step a resumed run keeps: the records of the evaluations in flight in the
    checkpoint are written again when they finish, and so is every record at or past the
    checkpoint's step (the final evaluation of a run that ended there is not on the schedule of an
    uninterrupted one). A checkpoint from before the slots existed holds no evaluation in flight;
    its run wrote the evaluation of the checkpoint's step before saving."""
    if legacy:
        return resumed_from - 1 if eval_every and resumed_from % eval_every else resumed_from
    return min([resumed_from] + in_flight) - 1
