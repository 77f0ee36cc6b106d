"""The long stability run (`python -m studies.envs.fidelity_robots --stability`) spans processes:
stopping and resuming from its state file must not change what it computes."""

import numpy as np
import pytest

from studies.envs.fidelity_robots import stability
from tests.studies._short_env import short_env

pytestmark = pytest.mark.studies


@pytest.mark.mjx_env("PointGoal2")  # in the worker of the other PointGoal2 tests
def test_a_resumed_stability_run_equals_one_run_straight_through(tmp_path):
    """The 64 x 10,000 run is cut into processes: stopping after 10 steps and resuming from the
    state file (shapes only, no reset compiled) must end where one 20-step run ends, bit for bit.
    PointGoal2 with 5-step episodes keeps it cheap (the programs of test_stability_episodes.py: 2
    envs, 5-step chunks) and puts episode ends inside both halves: the resume logic is the same
    for every robot and episode length."""
    env = short_env(5)
    part, whole = str(tmp_path / "part.npz"), str(tmp_path / "whole.npz")
    first = stability("PointGoal2", 2, 10, 5, 0, 1e9, state_path=part, env=env)
    resumed = stability("PointGoal2", 2, 20, 5, 0, 1e9, state_path=part, env=env)
    straight = stability("PointGoal2", 2, 20, 5, 0, 1e9, state_path=whole, env=env)
    assert first["steps_done"] == 10 and resumed["resumed_from_step"] == 10 and resumed["steps_done"] == 20
    assert resumed["seconds"] >= first["seconds"]  # the clock carries over
    done = stability("PointGoal2", 2, 20, 5, 0, 1e9, state_path=part, env=env)  # already there: returns at once
    assert done["steps_done"] == 20 and done["seconds"] == resumed["seconds"]
    for k in ("nonfinite_env_steps", "robot_z_min", "robot_z_max", "lowest_robot_geom_centre_z", "max_abs_qvel"):
        assert resumed[k] == straight[k], k
    with np.load(part) as a, np.load(whole) as b:
        arrays = [f for f in a.files if f != "summary"]
        assert arrays == [f for f in b.files if f != "summary"]
        for f in arrays:
            np.testing.assert_array_equal(a[f], b[f], err_msg=f)
