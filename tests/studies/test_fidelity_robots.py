"""The long stability study (`python -m studies.envs.fidelity_robots --stability`): its state file and
the running statistics a resumed run starts from."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from studies.envs.fidelity_robots import (PEN_EDGES, c_stability, fold, fresh_stats, load_run_state,
                                          save_run_state, stability_summary, stats_of)

pytestmark = pytest.mark.studies


def test_stability_state_file_round_trip_and_refusals(tmp_path):
    """The long stability run goes on across processes from its state file; a file of another
    env, batch or state layout must be refused rather than silently continued."""
    carry = ({"qpos": jnp.arange(6.0).reshape(2, 3), "n": jnp.array([1, 2], jnp.int32)}, jnp.zeros((2, 2), jnp.uint32))
    key = jax.random.key(7)
    summary = {"env": "CarGoal2", "batch": 2, "steps_done": 250}
    path = str(tmp_path / "s.npz")
    save_run_state(path, carry, key, summary)
    template = jax.eval_shape(lambda: carry)  # shapes only, as a resumed run passes them
    got, got_key, got_summary = load_run_state(path, template, "CarGoal2", 2)
    same = jax.tree_util.tree_map(lambda a, b: bool(jnp.array_equal(a, b)), got, carry)
    assert all(jax.tree_util.tree_leaves(same)) and got_summary == summary
    assert jnp.array_equal(jax.random.key_data(got_key), jax.random.key_data(key))
    with pytest.raises(SystemExit, match="not CarGoal2 x 3"):
        load_run_state(path, template, "CarGoal2", 3)
    wrong = ({"qpos": jnp.zeros((2, 4)), "n": jnp.zeros(2, jnp.int32)}, jnp.zeros((2, 2), jnp.uint32))
    with pytest.raises(SystemExit, match="do not match"):
        load_run_state(path, wrong, "CarGoal2", 2)


def test_stability_statistics_resume_where_they_stopped():
    """The MuJoCo C yardstick of the stability run, and the running statistics a resumed run starts
    from: folding two halves through a saved summary gives what folding the whole does."""
    r = c_stability("DoggoGoal2", 2, 30, 0)
    assert r["steps_done"] == 30 and r["batch"] == 2 and r["nonfinite_env_steps"] == 0
    assert 0.0 < r["robot_z_min"] <= r["robot_z_max"] < 0.5
    assert r["deepest_floor_contact_m"] is not None and r["deepest_floor_contact_m"] < 0.01  # the feet touch
    assert list(r["env_steps_floor_contact_below"]) == [str(e) for e in PEN_EDGES]

    rng = np.random.default_rng(0)
    chunks = [(rng.random(8) > 0.1, rng.random(8), rng.random(8), rng.random(8), -0.05 * rng.random(8)) for _ in range(2)]
    whole = fold(fresh_stats(), *(np.concatenate(c) for c in zip(*chunks)), seconds=2.0)
    half = fold(fresh_stats(), *chunks[0], seconds=1.0)
    again = fold(stats_of(stability_summary("X", "p", 8, 2, half, {})), *chunks[1], seconds=2.0)
    for k in ("nonfinite_env_steps", "env_steps_floor_contact_below"):
        assert again[k] == whole[k]
    for k in ("robot_z_min", "robot_z_max", "lowest_robot_geom_centre_z", "deepest_floor_contact_m"):
        assert again[k] == pytest.approx(whole[k], abs=1e-4)  # the summary rounds to 0.1 mm
