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
from tests.train._util import MJX, ROOT, comparable, records, run_train
from tests.train.test_eval_lanes import LENGTH, assert_same_metrics, lanes_and_evaluator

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


def test_lanes_give_the_separate_evaluators_metrics_on_pointgoal2():
    got, want = lanes_and_evaluator(ALGO, _short("PointGoal2"), seed=1)
    assert_same_metrics(got, want, **TOLERANCE)
    assert_same_metrics({k: got[k] for k in EXACT}, {k: want[k] for k in EXACT}, rtol=1e-6, atol=0)
    assert np.all(got["eval/length"] == LENGTH) and np.all(np.isfinite(got["eval/reward"]))


def test_packed_lanes_give_each_tasks_metrics_on_real_envs():
    got, want = lanes_and_evaluator(ALGO, [(_short("PointGoal2"), 1), (_short("PointPush2"), 1)], seed=2)
    assert_same_metrics(got, want, **TOLERANCE)
    assert_same_metrics({k: got[k] for k in EXACT}, {k: want[k] for k in EXACT}, rtol=1e-6, atol=0)


# One PointGoal2 member in lanes, episodes of 100 steps, evaluations every chunk of 100 iterations:
# the checkpoint at 200 holds the evaluation started there. Short episodes keep the slots few (2:
# every lane steps in every call, and a CPU pays each lane's full step) and the final drain short.
LANES_RUN = [*MJX, "--num-seeds", "1", "--episode-length", "100", "--chunk-steps", "200", "--eval-mode", "lanes",
             "--eval-every", "200", "--eval-episodes", "1", "--checkpoint-every", "200"]


def test_a_lanes_run_of_pointgoal2_resumes_exactly_with_an_evaluation_in_flight(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    assert run_train(*LANES_RUN, "--total-steps", "400", "--out", str(full)) == 0
    assert run_train(*LANES_RUN, "--total-steps", "200", "--out", str(part)) == 0
    assert run_train("--resume", str(part), "--total-steps", "400", "--no-progress") == 0
    assert [r["step"] for r in records(full, 0, "eval")] == [200, 400]
    assert all(r["eval/length"] == 100 for r in records(full, 0, "eval"))
    for kind in ("metrics", "eval"):
        assert comparable(records(full, 0, kind)) == comparable(records(part, 0, kind)), kind
    assert json.loads((part / "timing.json").read_text())["eval_mode"] == "lanes"
    from opac2_jax.run.build import restore_run

    sa, sb = restore_run(full).state, restore_run(part).state
    for x, y in zip(jax.tree.leaves(sa), jax.tree.leaves(sb), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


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
