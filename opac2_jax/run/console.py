"""What a run prints: the resolved config at the start, a progress line per chunk (the last finished
training episodes and the last evaluation), a summary at the end."""

from __future__ import annotations

import math
import pathlib
import sys
import time
from typing import Any

import numpy as np

from opac2_jax.run.flags import HPARAM_FLAGS

# TrainConfig fields whose resolved value is printed under another name: the hyperparameter flags
# as hparam.<name> (one value per member), the algorithm's static switches as algo.<name>, the
# physics overrides as parsed, the device count as devices and the run directory as out.
_SHOWN_RESOLVED = set(HPARAM_FLAGS) | {"num_q", "variant", "entropy", "physics", "devices", "out", "resume"}
# What a flag left unset means, for the flags whose None the run resolves per task.
_UNSET = {"episode_length": "the task's own"}


def _hparam_text(value: float | None) -> str:
    return "derived at init" if value is None else f"{value:g}"


def config_rows(record: dict[str, Any], run_dir: pathlib.Path) -> list[tuple[str, str]]:
    """(name, value) of every setting of a config.json record, each once and as the run uses it."""
    rows = [("out", str(run_dir))]
    rows += [(k, _UNSET.get(k, str(v)) if v is None else str(v)) for k, v in record["train_config"].items()
             if k not in _SHOWN_RESOLVED and k not in record["algo_config"]]
    physics = ", ".join(f"{k}={v}" for k, v in record["physics"].items())
    rows.append(("physics", physics or "the env's default"))
    rows.append(("devices", str(record["devices"])))
    rows += [(f"algo.{k}", str(v)) for k, v in record["algo_config"].items()]
    rows.append(("members", "; ".join(m["label"] for m in record["members"])))
    for k in record["members"][0]["hparams"]:
        values = sorted({m["hparams"][k] for m in record["members"]}, key=lambda x: (x is None, x or 0.0))
        rows.append((f"hparam.{k}", ", ".join(_hparam_text(x) for x in values)))
    rows.append(("device", record["device"]))
    if record.get("engine"):
        rows.append(("engine", record["engine"]))
    return rows


def print_config(record: dict[str, Any], run_dir: pathlib.Path) -> None:
    """The table of `config_rows` on stdout."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"opac2-jax: {record['algo']} on {record['env']}", show_header=False)
    for k, v in config_rows(record, run_dir):
        table.add_row(k, v)
    Console(stderr=False).print(table)


class Progress:
    """A rich progress bar with env-steps/s, updates/s and ETA on a terminal, plain progress lines
    every PLAIN_EVERY_S seconds otherwise (a log file), plus one line per chunk.

    A chunk's line gives the figures of the last training episodes that finished, at or before it,
    with the step they finished at, and those of the last evaluation: with many envs per member
    started together, training episodes all end in the same iteration, and most chunks end none."""

    PLAIN_EVERY_S = 30.0

    def __init__(self, total: int, start: int, enabled: bool, quiet: bool = False):
        self.enabled = enabled
        self.quiet = quiet  # processes other than 0 print nothing per chunk
        self.total = total
        self._bar = None
        self._start, self._t_start = start, time.time()
        self._t_plain = self._t_start
        self._episodes: tuple[int, dict[str, np.ndarray]] | None = None  # (step, figures) of the last finished
        self._eval: tuple[int, dict[str, np.ndarray]] | None = None  # (step, figures) of the last evaluation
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

    def update(self, step: int, m: dict[str, np.ndarray], episode_step: int | None = None) -> None:
        """After each chunk: its line. `m` is the chunk's record; `episode_step` the step at which its
        last training episodes finished (`episode_end_step`; None: at the chunk's end, `step`)."""
        if self._bar is not None:
            self._bar.update(self._task, completed=min(step, self.total), sps=float(m["perf/env_steps_per_s"][0]),
                             ups=float(np.sum(m["perf/updates_per_s"])))
        figures = {name: np.asarray(m[f"train/episode_{name}"], dtype=float)
                   for name in ("reward", "incentive", "cost")}
        if np.any(np.isfinite(figures["reward"])):
            self._episodes = (step if episode_step is None else episode_step, figures)
        self._print(f"step {step:>9,}  {self._episodes_text()}{self._eval_text()}")

    def _episodes_text(self) -> str:
        if self._episodes is None:
            return "episodes: none finished" + (" yet" if self._start == 0 else f" since step {self._start:,}")
        at, figures = self._episodes
        return f"episodes @ {at:>9,}  " + "  ".join(f"{name} {_ms(x)}" for name, x in figures.items())

    def _eval_text(self) -> str:
        if self._eval is None:
            return ""
        at, ev = self._eval
        return f"  eval @ {at:>9,}  reward {_ms(ev['eval/reward'])}  cost {_ms(ev['eval/cost'])}"

    def log_eval(self, step: int, ev: dict[str, np.ndarray], finished: int | None = None) -> None:
        """The evaluation of the members at `step`, whose episodes ended by step `finished`."""
        self._eval = (step, {k: np.asarray(ev[k], dtype=float) for k in ("eval/reward", "eval/cost")})
        played = f"  (episodes played by step {finished:,})" if finished is not None and finished != step else ""
        self._print(f"eval {step:>9,}  reward {_ms(ev['eval/reward'])}  cost {_ms(ev['eval/cost'])}  "
                    f"det reward {_ms(ev['eval_det/reward'])}  Q error {_ms(ev['diag/q_error'])}{played}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def episode_end_step(episodes: np.ndarray, step: int, num_envs: int) -> int | None:
    """The env step at which the last training episodes of a window of iterations finished.

    `episodes`: the episodes each iteration finished, [iterations, members], the last iteration
    ending at env step `step`; each iteration is `num_envs` steps. None when none finished."""
    episodes = np.asarray(episodes, dtype=float).reshape(len(episodes), -1)
    ended = np.flatnonzero(np.nansum(episodes, axis=1) > 0)
    return None if ended.size == 0 else step - (len(episodes) - 1 - int(ended[-1])) * num_envs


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


def print_summary(members: list[dict], final_eval: list[dict] | None, run_dir: pathlib.Path, compile_s: float,
                  train_s: float, step: int) -> None:
    """One row per member: its last evaluation."""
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
