"""The broadphase cull the Car and Doggo default to, checked with the cull study's MuJoCo C overlaps
(`python -m studies.envs.cull_check`)."""

import pytest

import envs_mjx
from studies.envs.cull_check import c_overlaps
from studies.envs.fidelity import constraint_rows

pytestmark = pytest.mark.studies


@pytest.mark.parametrize("name", ["CarPush2", "DoggoPush2"])  # the scenes with the most overlapping pairs
def test_broadphase_cull_keeps_every_possible_contact(name):
    """The MJX cull (max_geom_pairs) keeps k pairs per collision group: it must cover every pair whose
    bounding spheres overlap on random-action rollouts (MuJoCo C, no MJX compile), cut the
    constraint rows, and be off for the Point and in the faithful preset."""
    env = envs_mjx.make(name)
    k = env.physics.max_geom_pairs
    groups = c_overlaps(name, layouts=1, steps=150)
    assert k > 0 and max(g["pairs"] for g in groups.values()) > k  # it does cull something
    assert max(g["max_overlapping"] for g in groups.values()) <= k, groups
    assert max(g["max_overlapping"] for g in groups.values()) > 0  # the rollout did bring pairs together
    assert constraint_rows(env.mj_model) < 0.7 * constraint_rows(envs_mjx.make(name, max_geom_pairs=-1).mj_model)
    assert envs_mjx.make("PointGoal2").physics.max_geom_pairs == -1
    assert envs_mjx.Physics.faithful().max_geom_pairs == -1
