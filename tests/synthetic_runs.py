"""Small synthetic run directories in the CONTRACTS.md §3 format, with hand-checkable numbers.

Member ``seed`` of algorithm ``algo_bias`` on an env logs, at eval ``t`` (t = 1..n_evals, step
``t * step_size``): incentive = bias + seed + t, cost = 5 * (seed + 1) + t, reward = incentive - beta*cost.
So the mean of the last k evals is the value at t = n_evals - (k - 1) / 2.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path


def eval_record(step: int, t: int, seed: int, bias: float, beta: float) -> dict:
    """One eval/diag record of the synthetic law above."""
    incentive = bias + seed + t
    cost = 5.0 * (seed + 1) + t
    return {
        "step": step,
        "time": float(t),
        "eval/reward": incentive - beta * cost,
        "eval/incentive": incentive,
        "eval/cost": cost,
        "eval/goals": float(t),
        "eval/length": 1000.0,
        "diag/q_error": -bias * t / 10.0 + seed,
        "diag/q_error_norm": -0.1 * t + 0.01 * seed,
        "diag/td_val_var": (1.0 + seed) * 10.0 ** (-t / 5.0) if bias else math.nan,
        "diag/td_val_mean": 0.1,
    }


def train_record(step: int, t: int, seed: int, bias: float) -> dict:
    """One training record; enough keys for the analysis and plots to find."""
    return {
        "step": step,
        "time": float(t),
        "train/episode_reward": bias + seed + t - 1.0,
        "train/episode_incentive": bias + seed + t,
        "train/episode_cost": 5.0,
        "loss/critic": 1.0 / t,
        "alpha": 0.1,
    }


def _write_jsonl(path: Path, records: list[dict]) -> None:
    """Write records the way train.py does (NaN as the bare NaN token)."""
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def _write_csv(path: Path, records: list[dict]) -> None:
    """CSV twin of the JSONL file (NaN as an empty cell)."""
    keys = list(records[0])
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=keys)
        writer.writeheader()
        for r in records:
            writer.writerow({k: "" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()})


def make_run(
    root: Path,
    algo: str,
    env: str,
    seeds: tuple[int, ...] = (0, 1, 2),
    beta: float = 0.1,
    bias: float = 10.0,
    n_evals: int = 6,
    step_size: int = 1000,
    fmt: str = "jsonl",
    total_steps: int | None = None,
    config_extra: dict | None = None,
) -> Path:
    """Write one run directory ``root/<algo>_<env>[_b0]`` and return its path; ``total_steps`` (default
    ``n_evals * step_size``, a finished run) larger than that makes a run cut short."""
    run = root / (f"{algo}_{env}" + ("_b0" if beta == 0 else ""))
    (run / "members").mkdir(parents=True)
    members = [
        {"index": k, "seed": s, "label": f"seed={s} beta={beta:g}", "hparams": {"beta": beta, "lr": 3e-4}}
        for k, s in enumerate(seeds)
    ]
    config = {"algo": algo, "env": env, "total_steps": total_steps or n_evals * step_size, "num_envs": 4,
              "variant": "default", "entropy": "bonus", "num_q": None, "members": members, **(config_extra or {})}
    (run / "config.json").write_text(json.dumps(config))
    writer = _write_jsonl if fmt == "jsonl" else _write_csv
    for k, s in enumerate(seeds):
        member_dir = run / "members" / str(k)
        member_dir.mkdir()
        ts = range(1, n_evals + 1)
        writer(member_dir / f"eval.{fmt}", [eval_record(t * step_size, t, s, bias, beta) for t in ts])
        writer(member_dir / f"metrics.{fmt}", [train_record(t * step_size, t, s, bias) for t in ts])
    return run


def write_provenance(run: Path, commit: str, card: str, timing: dict | None = None,
                     exit_line: str | None = None) -> None:
    """The files the GPU launcher adds beside a run: commit.txt, card.txt, timing.json, and a train.log
    ending in the launcher's exit line where one is given."""
    (run / "commit.txt").write_text(commit + "\n")
    (run / "card.txt").write_text(card + "\n")
    if timing is not None:
        (run / "timing.json").write_text(json.dumps(timing))
    (run / "train.log").write_text("done: the run's console\n" + (exit_line + "\n" if exit_line else ""))


def make_suite(root: Path, fmt: str = "jsonl") -> list[Path]:
    """2 algorithms x 2 envs x 3 seeds: opac2 (bias 10) and sac (bias 0) on PointGoal2 and CarButton2."""
    return [
        make_run(root, algo, env, bias=bias, fmt=fmt)
        for algo, bias in (("opac2", 10.0), ("sac", 0.0))
        for env in ("PointGoal2", "CarButton2")
    ]
