"""What a run prints: the config at the start, every setting once with the value the run uses, and\nthe chunk lines, which carry the last finished training episodes and the last evaluation."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from opac2_jax.run import checks, console, plan
from opac2_jax.run import folder as rundir
from opac2_jax.run.flags import HPARAM_FLAGS, TrainConfig, config_to_json
from opac2_jax.training import loop


def _record(cfg: TrainConfig, physics: dict | None = None) -> dict:
    task = plan.resolve(cfg, check_run_dir=False).tasks[0]
    return rundir.config_record(config_to_json(cfg), physics or {}, task.algo_config,
                                [m.record() for m in task.members], devices=1, processes=1, device="cpu",
                                matmul_precision="highest")


@pytest.mark.parametrize("algo", ["opac2", "sac", "td3"])
def test_each_setting_once_and_resolved(algo):
    cfg = TrainConfig(algo=algo, env="PointGoal2", beta="0.05,0.1")
    rows = console.config_rows(_record(cfg), pathlib.Path("runs/here"))
    names = [name for name, _ in rows]
    assert len(names) == len(set(names))
    values = dict(rows)
    assert "None" not in values.values()
    assert not set(HPARAM_FLAGS) & set(names)  # shown as hparam.<name> only
    assert values["hparam.lr"] == "0.0001" and values["hparam.beta"] == "0.05, 0.1"
    assert values["out"] == str(pathlib.Path("runs/here")) and values["algo.batch_size"] == "256"
    assert "batch_size" not in values and "num_q" not in values


def test_opac2_switches_print_as_used():
    rows = dict(console.config_rows(_record(TrainConfig(algo="opac2", env="DoggoButton2")), pathlib.Path("r")))
    assert rows["algo.activation"] == "tanh" and rows["algo.num_q"] == "1"
    assert rows["algo.state_dependent_std"] == "True" and rows["hparam.lr"] == "5e-05"
    assert rows["hparam.target_entropy"] == "derived at init"


def test_physics_overrides_and_the_printed_table(capsys):
    cfg = TrainConfig(algo="sac", env="PointGoal2", physics="timestep=0.004")
    record = _record(cfg, checks.physics_options(cfg.physics))
    assert dict(console.config_rows(record, pathlib.Path("r")))["physics"] == "timestep=0.004"
    console.print_config(record, pathlib.Path("r"))
    out = capsys.readouterr().out
    assert "hparam.lr" in out and "0.0001" in out and "None" not in out


def _window(first: int, count: int, num_envs: int, ends_every: int, figures: dict[int, float]) -> dict:
    """Per-iteration rows of `count` iterations of 2 members from iteration `first` on: every env of a
    member starts together, so all its `num_envs` episodes end in every `ends_every`-th iteration,
    with reward figures[that iteration] (member 0) and figures - 0.2 (member 1)."""
    rows = {k: np.zeros((count, 2)) for k in loop.EPISODE_KEYS}
    for i in range(count):
        it = first + i + 1  # iterations done once this one has run
        if it % ends_every == 0:
            r = np.array([figures[it], figures[it] - 0.2])
            rows["episodes"][i] = num_envs
            for k, v in (("reward", r), ("incentive", r + 1.0), ("cost", np.array([40.0, 42.0]))):
                rows[k][i] = num_envs * v
    rows["updates"] = np.full((count, 2), float(num_envs))
    return rows


def test_lines_between_episode_ends_carry_the_last_finished_figures(capsys):
    # 256 envs per member, 39 iterations per chunk, 1,000-step episodes that all end together
    # (iterations 1,000 and 2,000), as in the GPU runs of results/README.md.
    num_envs, chunk, figures = 256, 39, {1000: 3.1, 2000: 4.2}
    progress = console.Progress(total=2100 * num_envs, start=0, enabled=False)
    lines: dict[int, str] = {}
    for first in range(0, 2100, chunk):
        count = min(chunk, 2100 - first)
        step = (first + count) * num_envs
        rows = _window(first, count, num_envs, 1000, figures)
        progress.update(step, loop.summarize(rows, xp=np), console.episode_end_step(rows["episodes"], step, num_envs))
        lines[step] = capsys.readouterr().out.strip()
        if step == 109_824:  # the first evaluation of those runs; its own line is not a chunk's
            progress.log_eval(step, {"eval/reward": np.array([1.5, 2.5]), "eval/cost": np.array([30.0, 50.0]),
                                     "eval_det/reward": np.array([1.0, 1.0]), "diag/q_error": np.array([0.5, 0.7])})
            capsys.readouterr()
    steps = sorted(lines)
    before = [s for s in steps if s < 256_000]
    between = [s for s in steps if 256_000 <= s < 512_000]
    after = [s for s in steps if s >= 512_000]
    assert len(before) == 25 and len(between) == 26 and after
    assert all("episodes: none finished yet" in lines[s] for s in before)
    assert all("eval" not in lines[s] for s in steps if s <= 109_824)
    want = "episodes @   256,000  reward    3.00 ±  0.10  incentive    4.00 ±  0.10  cost   41.00 ±  1.00"
    # the chunk that holds iteration 1,000 ends at 259,584; every later line until the next end repeats it
    assert between[0] == 259_584 and all(want in lines[s] for s in between), lines[between[-1]]
    assert all("eval @   109,824  reward    2.00 ±  0.50  cost   40.00 ± 10.00" in lines[s]
               for s in steps if s > 109_824)
    assert all("episodes @   512,000  reward    4.10 ±" in lines[s] for s in after)
    assert "n/a" not in "".join(lines[s] for s in between + after)


def test_episode_end_step_and_a_resumed_run(capsys):
    episodes = np.zeros((39, 2))
    assert console.episode_end_step(episodes, 9_984, 256) is None
    episodes[10, 1] = 256  # a member's envs end in the window's 11th iteration
    assert console.episode_end_step(episodes, 9_984, 256) == 9_984 - 28 * 256
    progress = console.Progress(total=10**6, start=300_000, enabled=False)
    progress.update(309_984, loop.summarize({k: np.zeros((39, 2)) for k in (*loop.EPISODE_KEYS, "updates")}, xp=np))
    assert "episodes: none finished since step 300,000" in capsys.readouterr().out
