"""Evaluation lanes: episodes stepped inside the training iterations give the separate evaluator's
metrics; a run with lanes resumes exactly with evaluations in flight and still ends with its final one."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax.algos import ALGORITHMS
from opac2_jax.testing.toy_env import ToyPointGoal
from opac2_jax.training.eval_lanes import slot_count
from opac2_jax.training.evaluation import Evaluator, PackedEvaluator
from opac2_jax.training.loop import LoopSpec, TaskBlock, Trainer
from tests.train._util import TOY, TOY_GROUP, comparable, records, run_train

LENGTH = 20
SPEC = LoopSpec(num_envs=2, utd=1, batch_size=8, buffer_size=256, val_buffer_size=32, val_every=3,
                initial_steps=8, update_after=8, chunk_iterations=10, eval_slots=2, eval_episodes=2,
                q_error_horizon=10)


def _hparams(algo, n):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *[algo.HParams().replace(beta=jnp.float32(0.1))] * n)


def _copy(tree):
    return jax.tree.map(lambda x: jnp.array(x, copy=True), tree)


def start_slot(trainer, state, keys, label: int, slot: int):
    """`state` with evaluation slot `slot` started on its members' learners, labelled `label`."""
    evals, clock = jax.jit(trainer.lanes.start)(state.members.evals, state.eval_clock, state.members.train,
                                                state.members.val_buffer, keys, jnp.int32(label), jnp.int32(slot))
    return state.replace(members=state.members.replace(evals=evals), eval_clock=clock)


def _lanes_metrics(trainer, state, keys, label):
    """Start a slot on `state`, train LENGTH more iterations (the lanes step along), collect it."""
    m = trainer.lanes
    state = start_slot(trainer, state, keys, label, slot=1)
    for _ in range(LENGTH // SPEC.chunk_iterations):
        state, _ = trainer.chunk(state)
    clock, labels, metrics = jax.jit(m.collect)(state.members.evals, state.eval_clock)
    assert np.asarray(labels).tolist() == [-1, label]  # only the slot started is finished, labelled
    assert np.asarray(clock.label).tolist() == [-1, -1]  # and freed
    return {k: np.asarray(v[:, 1]) for k, v in metrics.items()}


def lanes_trainer(algo, tasks) -> Trainer:
    """The trainer of `lanes_and_evaluator`. `tasks`: one env (its 2 members) or [(env, members), ...],
    a packed program."""
    packed = isinstance(tasks, list)
    return Trainer([TaskBlock(env, n) for env, n in tasks] if packed else tasks, algo,
                   algo.Config(hidden=(16, 16)), SPEC)


def lanes_and_evaluator(algo, tasks, seed: int, trainer: Trainer | None = None) -> tuple[dict, dict]:
    """The lanes' metrics of a trained snapshot and the separate evaluator's of the same snapshot and
    keys. `tasks` as `lanes_trainer` takes them; `trainer`: that trainer built already (its programs
    compiled once for several tests)."""
    packed = isinstance(tasks, list)
    trainer = trainer or lanes_trainer(algo, tasks)
    members = sum(n for _, n in tasks) if packed else 2
    state = trainer.init(jax.random.split(jax.random.PRNGKey(seed), members), _hparams(algo, members))
    state, _ = trainer.chunk(state)  # past the start of the updates: a trained snapshot
    keys = jax.random.split(jax.random.PRNGKey(seed + 6), members)
    snapshot = _copy((state.members.train, state.members.val_buffer))
    got = _lanes_metrics(trainer, state, keys, label=20)
    ev = SPEC.eval_episodes, SPEC.q_error_horizon, SPEC.batch_size
    evaluator = PackedEvaluator(trainer.blocks, algo, *ev) if packed else Evaluator(tasks, algo, *ev)
    return got, {k: np.asarray(v) for k, v in evaluator.evaluate(*snapshot, keys).items()}


def assert_same_metrics(got: dict, want: dict, rtol: float = 1e-5, atol: float = 1e-6) -> None:
    assert set(got) == set(want)
    for k, v in want.items():
        np.testing.assert_allclose(got[k], v, rtol=rtol, atol=atol, err_msg=k)


@pytest.mark.parametrize("name", ["sac", "td3"])
def test_lanes_give_the_separate_evaluators_metrics(name):
    got, want = lanes_and_evaluator(ALGORITHMS[name], ToyPointGoal(episode_length=LENGTH), seed=1)
    assert_same_metrics(got, want)
    assert np.all(np.isfinite(got["diag/td_val_var"]))  # the snapshot's validation buffer was filled


def test_packed_lanes_give_each_tasks_metrics():
    narrow, wide = ToyPointGoal(episode_length=LENGTH), ToyPointGoal(episode_length=LENGTH, extra_obs=2)
    assert_same_metrics(*lanes_and_evaluator(ALGORITHMS["sac"], [(narrow, 2), (wide, 1)], seed=2))


def test_lanes_leave_training_as_it_is():
    """The training envs, buffers and learners of a run with lanes are those of a run without."""
    algo = ALGORITHMS["sac"]
    env = ToyPointGoal(episode_length=LENGTH)
    with_lanes = Trainer(env, algo, algo.Config(hidden=(16, 16)), SPEC)
    without = Trainer(env, algo, algo.Config(hidden=(16, 16)), dataclasses.replace(SPEC, eval_slots=0))
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    a = with_lanes.init(keys, _hparams(algo, 2))
    b = without.init(keys, _hparams(algo, 2))
    a = start_slot(with_lanes, a, keys, label=0, slot=0)
    for _ in range(2):
        a, _ = with_lanes.chunk(a)
        b, _ = without.chunk(b)
    a = a.replace(members=a.members.replace(evals=None), eval_clock=None)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)


def test_slot_count_leaves_a_free_slot_for_every_evaluation():
    # 1M-step GPU runs: evaluations 2,500 iterations apart, episodes of 1,000: one running, one final.
    assert slot_count(1000, 40, 100_000, 250) == 2
    # Evaluations every chunk of 50 iterations with episodes of 50: one finishing as the next starts.
    assert slot_count(50, 5, 250, 50) == 2
    assert slot_count(1000, 5, 250, 50) == 8  # capped: the host drains the oldest past this
    assert slot_count(1000, 40, 0, 250) == 0


LANES = [*TOY, "--eval-mode", "lanes"]


@TOY_GROUP
def test_a_run_with_lanes_resumes_exactly_with_an_evaluation_in_flight(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    args = ["--algo", "sac", *LANES]
    assert run_train(*args, "--total-steps", "1000", "--out", str(full)) == 0
    # The checkpoint at 500 holds the evaluation started there; the stopped run drains it to write it.
    assert run_train(*args, "--total-steps", "500", "--out", str(part)) == 0
    assert [r["step"] for r in records(part, 0, "eval")] == [500]
    assert run_train("--resume", str(part), "--total-steps", "1000", "--no-progress") == 0
    assert [r["step"] for r in records(full, 0, "eval")] == [500, 1000]
    for kind in ("metrics", "eval"):
        assert comparable(records(full, 0, kind)) == comparable(records(part, 0, kind)), kind
    from opac2_jax.run.build import restore_run

    sa, sb = restore_run(full).state, restore_run(part).state
    for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@TOY_GROUP
def test_a_run_with_lanes_ends_with_its_final_evaluation(tmp_path):
    out = tmp_path / "run"
    assert run_train(*LANES, "--total-steps", "750", "--out", str(out)) == 0
    evals = records(out, 0, "eval")
    assert [r["step"] for r in evals] == [500, 750]  # the last off the schedule, played by the drain
    assert all(np.isfinite(r["eval/reward"]) and np.isfinite(r["diag/q_error"]) for r in evals)
    import json

    timing = json.loads((out / "timing.json").read_text())
    assert timing["eval_mode"] == "lanes" and timing["eval_drain_steps"] == 50
