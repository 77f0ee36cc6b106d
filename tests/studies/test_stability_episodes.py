"""The stability run as whole episodes (studies/envs/stability_episodes.py): the equivalence it rests on,
and its bookkeeping. PointGoal2 with 5-step episodes keeps the compiled parts cheap; the fresh reset
runs through the env tests' shared PointGoal2 programs (tests/envs/_helpers.py: a reset does not
depend on the episode length)."""

import json
import time

import jax
import numpy as np
import pytest

from studies.envs import stability_episodes as se
from studies.envs.fidelity_robots import random_action_program

from tests.envs import _helpers as H
from tests.studies._short_env import short_env

pytestmark = pytest.mark.studies


@pytest.mark.mjx_env("PointGoal2")
def test_an_ended_episode_restarts_exactly_as_a_fresh_reset():
    """64 envs x 10,000 steps = 640 episodes only if nothing outlives a reset: the state after the
    auto-reset must equal a fresh reset from the same keys: integers and keys exactly, floats to
    float32 rounding (the two are different compiled programs, so XLA may round a few matrix
    entries differently: ~6e-8 seen), far below anything an old episode could leave behind.
    (The same compiled program as the next test's blocks: 2 envs, 5-step episodes, 5-step chunks.)"""
    env = short_env(5)
    reset, run = random_action_program(env, 2, 5)
    state, keys = reset(jax.random.PRNGKey(3))
    (after, _), _ = run((state, keys), jax.random.key(7))  # the 5th step ends both episodes
    fresh = H.reset_from_keys(H.programs("PointGoal2"), jax.vmap(jax.random.split)(keys)[:, 0])  # keys unused until then
    assert not np.array_equal(np.asarray(after.info["final_obs"]), np.asarray(after.obs))  # it did reset
    for name in ("data", "obs", "info"):
        a, b = getattr(after, name), getattr(fresh, name)
        if name == "info":
            a = {k: v for k, v in a.items() if k != "final_obs"}
        la, lb = jax.tree_util.tree_leaves_with_path(a), jax.tree_util.tree_leaves(b)
        assert len(la) == len(lb), name
        for (path, x), y in zip(la, lb):
            x, y, where = np.asarray(x), np.asarray(y), f"{name}{jax.tree_util.keystr(path)}"
            if np.issubdtype(x.dtype, np.floating):
                np.testing.assert_allclose(x, y, rtol=0, atol=1e-6, err_msg=where)
            else:
                np.testing.assert_array_equal(x, y, err_msg=where)


@pytest.mark.mjx_env("PointGoal2")
def test_blocks_run_whole_episodes_with_their_seeds_and_stop_at_the_budget():
    rows = []
    se.run_blocks("PointGoal2", [2, 2], [1000, 1001], 5, time.time() + 1e6, rows.append, env=short_env(5))
    assert [(r["seed"], r["episodes"], r["steps_done"], r["batch"]) for r in rows] == [(1000, 2, 5, 2), (1001, 2, 5, 2)]
    assert [r["action_seed"] for r in rows] == [se.ACTION_OFFSET + 1000, se.ACTION_OFFSET + 1001]
    assert all(r["nonfinite_env_steps"] == 0 and r["robot_z_min"] > 0 for r in rows)
    assert rows[0]["robot_z_min"] != rows[1]["robot_z_min"] or rows[0]["max_abs_qvel"] != rows[1]["max_abs_qvel"]
    late = []
    se.run_blocks("PointGoal2", [2], [1002], 5, time.time() + 1.0, late.append, env=short_env(5))
    assert late == []  # predicted past the deadline: not started


def _row(env, seed, episodes, **kw):
    r = {"env": env, "seed": seed, "episodes": episodes, "batch": episodes, "steps_done": 1000,
         "nonfinite_env_steps": 0, "robot_z_min": 0.07, "robot_z_max": 0.25, "lowest_robot_geom_centre_z": 0.01,
         "max_abs_qvel": 80.0, "deepest_floor_contact_m": -0.04, "device": "NVIDIA H100 80GB HBM3",
         "env_steps_floor_contact_below": {str(e): 0 for e in se.PEN_EDGES}}
    return {**r, **kw}


def test_the_plan_counts_the_continuous_runs_whole_episodes_and_the_blocks():
    record = {"runs": [{"env": "DoggoGoal2", "batch": 64, "steps_done": 4000}],
              "blocks": [_row("DoggoGoal2", 1000, 192)]}
    assert se.episodes_done(record, "DoggoGoal2") == 256 + 192
    sizes, seeds = se.plan(record, "DoggoGoal2", 128)
    assert sizes == [128, 64] and seeds == [1001, 1002]  # 640 - 448 = 192
    sizes, seeds = se.plan(record, "CarGoal2", 192)  # nothing done yet: 640 = 3 x 192 + 64
    assert sizes == [192, 192, 192, 64] and seeds == [1000, 1001, 1002, 1003]
    assert se.plan({"blocks": [_row("CarGoal2", 1000, 640)]}, "CarGoal2", 192) == ([], [])


def test_totals_take_the_extremes_and_count_floor_contacts_where_they_were_counted():
    below = {str(e): 0 for e in se.PEN_EDGES}
    record = {"runs": [{"env": "DoggoGoal2", "batch": 64, "steps_done": 4000, "nonfinite_env_steps": 0,
                        "robot_z_min": 0.0674, "robot_z_max": 0.26, "lowest_robot_geom_centre_z": 0.0057,
                        "max_abs_qvel": 85.3, "deepest_floor_contact_m": -0.0485, "floor_contact_counted_from_step": 1250,
                        "env_steps_floor_contact_below": {**below, "-0.01": 100}}],
              "blocks": [_row("DoggoGoal2", 1000, 192, robot_z_min=0.06, max_abs_qvel=90.0,
                              env_steps_floor_contact_below={**below, "-0.01": 7})]}
    t = se.combine(record, "DoggoGoal2")
    assert t["episodes"] == 448 and t["env_steps"] == 64 * 4000 + 192 * 1000
    assert t["robot_z_min"] == 0.06 and t["max_abs_qvel"] == 90.0 and t["deepest_floor_contact_m"] == -0.0485
    assert t["floor_contact_env_steps_counted"] == 64 * 2750 + 192 * 1000
    assert t["env_steps_floor_contact_below"]["-0.01"] == 107
    with pytest.raises(ValueError, match="CarGoal2"):
        se.combine(record, "CarGoal2")


def test_bad_arguments_and_a_missing_record_get_one_line(tmp_path, capsys):
    rec = tmp_path / "r.json"
    rec.write_text(json.dumps({"runs": [], "blocks": []}))
    for argv, msg in ((["--envs", "DogoGoal2"], "unknown env"), (["--envs", "CarGoal2", "--chunk", "300"], "divide"),
                      (["--envs", "CarGoal2", "--block", "0"], "positive")):
        with pytest.raises(SystemExit):
            se.main(["--record", str(rec), "--out", str(tmp_path / "o.jsonl"), *argv])
        assert msg in capsys.readouterr().err
    with pytest.raises(SystemExit, match="cannot read the stability record"):
        se.main(["--record", str(tmp_path / "none.json"), "--out", str(tmp_path / "o.jsonl"), "--envs", "CarGoal2"])
    rec.write_text(json.dumps({"blocks": [_row("CarGoal2", 1000, 640)]}))
    se.main(["--record", str(rec), "--out", str(tmp_path / "o.jsonl"), "--envs", "CarGoal2"])  # done: nothing to run
    assert "640 of 640 episodes done; 0 block(s)" in capsys.readouterr().out
    assert not (tmp_path / "o.jsonl").exists()
