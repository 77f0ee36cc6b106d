"""The refused-step check's cost study compares the env's step with the same step without the check:
the second program must really be that step (NaN goes through it), and be the same step otherwise."""

import json

import jax.numpy as jnp
import numpy as np

from envs_mjx.navigation import REWARD_EXCEPTION
from studies.envs import exception_cost

SIZES = ("PointGoal2", 2, 2)  # env, envs, steps: the same programs in both tests (compilation cache)


def test_the_unchecked_program_is_the_step_without_the_check():
    states, actions, checked, unchecked = exception_cost._programs(*SIZES, "jax")
    nan = jnp.full_like(actions, jnp.nan)
    end_c, rewards_c = checked(states, nan)
    end_u, _ = unchecked(states, nan)
    assert np.all(np.asarray(rewards_c)[0] == REWARD_EXCEPTION)
    assert np.isfinite(np.asarray(end_c.obs)).all()
    assert not np.isfinite(np.asarray(end_u.obs)).all()  # the check is gone: the NaN control reached the physics
    (_, r_c), (_, r_u) = checked(states, actions), unchecked(states, actions)
    np.testing.assert_allclose(np.asarray(r_c), np.asarray(r_u), rtol=1e-5, atol=1e-6)


def test_the_study_writes_both_times_per_env(tmp_path):
    out = tmp_path / "cost.json"
    exception_cost.main(["--envs", SIZES[0], "--num-envs", str(SIZES[1]), "--steps", str(SIZES[2]),
                         "--repeats", "1", "--out", str(out)])
    (row,) = json.loads(out.read_text())["rows"]
    assert row["env"] == "PointGoal2" and row["impl"] == "jax"
    assert row["ms_per_step"]["checked"] > 0 and row["ms_per_step"]["unchecked"] > 0
    assert row["overhead_frac"] == row["ms_per_step"]["checked"] / row["ms_per_step"]["unchecked"] - 1.0
