"""The paths a GPU's defaults pick (`opac2_jax.training.backend_defaults`), run on a CPU with real envs:
evaluation lanes on PointGoal2 alone and packed with PointPush2 give the separate evaluator's
metrics, a lanes run of PointGoal2 resumes exactly with an evaluation in flight, and train.py trains
under MuJoCo Warp (its CPU path) with lanes on a Point and a Car env."""

from __future__ import annotations

import json
import re

import jax
import numpy as np
import pytest

import envs_mjx
from envs_mjx.engine import warp_available
from opac2_jax.algos import ALGORITHMS
from opac2_jax.training import backend_defaults
from tests.train._util import MJX, ROOT, records, run_train
from tests.train.test_eval_lanes import (LENGTH, _copy, assert_same_metrics, lanes_and_evaluator, lanes_trainer,
                                         start_slot)

ALGO = ALGORITHMS["sac"]
# Lanes and the separate evaluator compute the same functions of the same keys, but in vmapped calls of
# other batch sizes, whose float arithmetic XLA's CPU code may round differently; lidar bins turn a
# last-bit difference of a position into a different observation, so a real env's episode can move
# off by millimetres within 20 steps. The separate evaluator does so against itself: member 0's
# mean-action incentive here is -0.00502 evaluated with 2 members and -0.00532 alone. Episode
# metrics are compared within that spread (a wrong key, slot, member or step gives far larger
# differences); what involves no env step (the validation TD statistics) and lengths are exact.
TOLERANCE = {"rtol": 0.25, "atol": 0.01}
EXACT = ("diag/td_val_mean", "diag/td_val_var", "diag/td_val_sq_var", "eval/length", "eval_det/length")


def _short(name: str):
    """A real task whose episodes end after LENGTH steps, so a lanes slot finishes inside two chunks."""
    env = envs_mjx.make(name, impl="jax", nworld=1)
    env.episode_length = LENGTH
    return env


@pytest.fixture(scope="module")
def pointgoal2():
    """PointGoal2 (20-step episodes) and its lanes trainer, shared so its programs compile once."""
    env = _short("PointGoal2")
    return env, lanes_trainer(ALGO, env)


def test_lanes_give_the_separate_evaluators_metrics_on_pointgoal2(pointgoal2):
    env, trainer = pointgoal2
    got, want = lanes_and_evaluator(ALGO, env, seed=1, trainer=trainer)
    assert_same_metrics(got, want, **TOLERANCE)
    assert_same_metrics({k: got[k] for k in EXACT}, {k: want[k] for k in EXACT}, rtol=1e-6, atol=0)
    assert np.all(got["eval/length"] == LENGTH) and np.all(np.isfinite(got["eval/reward"]))


def test_packed_lanes_give_each_tasks_metrics_on_real_envs():
    got, want = lanes_and_evaluator(ALGO, [(_short("PointGoal2"), 1), (_short("PointPush2"), 1)], seed=2)
    assert_same_metrics(got, want, **TOLERANCE)
    assert_same_metrics({k: got[k] for k in EXACT}, {k: want[k] for k in EXACT}, rtol=1e-6, atol=0)


def test_a_lanes_run_of_pointgoal2_resumes_exactly_with_an_evaluation_in_flight(pointgoal2, tmp_path):
    """A PointGoal2 run with an evaluation half played is checkpointed and restored into a fresh
    state; the restored run is the run, leaf for leaf, and goes on as it does: the next chunk gives
    the same state and finishes the evaluation with the same metrics. (train.py's side of a resume
    with lanes, the host's records and the drain, is tested on the toy env in test_eval_lanes.py.)"""
    from opac2_jax.run.build import init_inputs
    from opac2_jax.training.checkpoint import Checkpointer

    _, trainer = pointgoal2
    keys, hparams = init_inputs([0, 1], [ALGO.HParams()] * 2)
    state, _ = trainer.chunk(trainer.init(keys, hparams))  # a chunk in: buffers filled, updates begun
    state = start_slot(trainer, state, keys, label=10, slot=0)
    state, _ = trainer.chunk(state)  # 10 of the evaluation's 20 steps played
    assert np.asarray(state.eval_clock.label).tolist()[0] == 10  # the slot is in flight
    ckpt = Checkpointer(tmp_path, keep=1, with_buffers=True)
    ckpt.save(state, {"step": int(state.step)})
    restored, _ = ckpt.restore(trainer.init(keys, hparams))
    ckpt.close()
    for x, y in zip(jax.tree.leaves(restored), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    went_on, _ = trainer.chunk(_copy(state))
    resumed, _ = trainer.chunk(restored)
    for x, y in zip(jax.tree.leaves(resumed), jax.tree.leaves(went_on), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    collect = jax.jit(trainer.lanes.collect)
    (_, labels_a, got), (_, labels_b, want) = (collect(s.members.evals, s.eval_clock) for s in (resumed, went_on))
    assert np.asarray(labels_a).tolist() == np.asarray(labels_b).tolist() and 10 in np.asarray(labels_a).tolist()
    for k, v in want.items():
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(v), err_msg=k)


@pytest.mark.skipif(not warp_available(), reason="warp-lang is not installed (pip install -e '.[warp]')")
@pytest.mark.xdist_group("gpu-defaults-warp")  # a work unit of its own, beside the lanes tests' (tests/conftest.py)
@pytest.mark.parametrize("env_name", ["PointGoal2", "CarGoal2"])
def test_train_py_under_warp_with_lanes(tmp_path, env_name):
    """The GPU's engine and eval mode together: train.py steps Warp worlds (training envs and lanes in
    one call, the contact pool sized for both) and ends with its evaluation."""
    out = tmp_path / env_name
    # One member and one evaluation, at the end: the fewest lanes (a CPU steps each Warp world in turn);
    # episodes of 100 steps, so the final evaluation's drain is 100 calls.
    args = [*MJX, "--env", env_name, "--num-seeds", "1", "--physics", "impl=warp", "--eval-mode", "lanes",
            "--episode-length", "100", "--total-steps", "200", "--eval-every", "100000", "--eval-episodes", "1",
            "--out", str(out)]
    assert run_train(*args) == 0
    config = json.loads((out / "config.json").read_text())
    timing = json.loads((out / "timing.json").read_text())
    assert config["engine"] == "warp" and timing["eval_mode"] == "lanes" and timing["steps"] == 200
    train = records(out, 0)
    assert train[-1]["step"] == 200 and np.isfinite(train[-1]["loss/q"])
    ev = records(out, 0, "eval")[-1]
    assert ev["step"] == 200 and ev["eval/length"] == 100 and ev["eval_det/length"] == 100
    assert np.isfinite(ev["eval/reward"]) and np.isfinite(ev["diag/q_error"])


def test_every_default_of_a_gpu_has_cpu_tests_that_exist():
    """No row of the table names a test that is not here, and each row has one."""
    for row in backend_defaults.TABLE:
        assert row.tests, row.option
        for node in row.tests:
            path, name = node.split("::")
            assert re.search(rf"^def {re.escape(name)}\(", (ROOT / path).read_text(), re.M), node


def test_the_auto_table_in_contracts_is_the_modules():
    text = (ROOT / "docs" / "CONTRACTS.md").read_text()
    assert backend_defaults.markdown() in text


def test_auto_decides_by_backend():
    assert backend_defaults.eval_mode("gpu") == "lanes" and backend_defaults.eval_mode("cuda") == "lanes"
    assert backend_defaults.eval_mode("cpu") == "separate"
    from envs_mjx.engine import resolve_impl

    assert resolve_impl("auto") == "jax"  # the engine row's CPU value, on this CPU
