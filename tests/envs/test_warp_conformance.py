"""The Safety-Gymnasium conformance trajectories under the MuJoCo Warp engine (CPU device), and Safety
Gym's own scene under Warp against MuJoCo C.

The same free episodes, tolerances and cost checks as `test_conformance.py::test_trajectory`, run
through `make(name, impl="warp")`. Warp follows the references on the Car's Button2 and Push2
episodes, where the JAX engine's float32 solve diverges (its strict xfails there)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from envs_mjx.engine import warp_available
from tests.envs._helpers import BATCH
from tests.envs.test_conformance import TRAJ_XY_TOL, TRAJ_YAW_TOL, _check_trajectories
from tests.envs.test_warp import _c_push, _push_rollout

pytestmark = pytest.mark.skipif(not warp_available(), reason="warp-lang is not installed (pip install -e '.[warp]')")

# The Car envs where only Warp conforms run in CI; the others (~50 s each on 2 cores) on request.
ON_REQUEST = pytest.mark.skipif(not os.environ.get("CONFORMANCE_WARP_ALL"),
                                reason="passes under the JAX engine too; CONFORMANCE_WARP_ALL=1 runs it")


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", ("CarButton2", "CarPush2") + tuple(
    pytest.param(n, marks=ON_REQUEST) for n in ("PointGoal2", "PointButton2", "PointPush2", "CarGoal2")))
def test_warp_trajectory(env_name):
    """Point: 2 cm / 0.05 rad against Safety-Gymnasium; Car: 5 cm / 0.1 rad against MuJoCo 4's replay
    of Safety-Gymnasium's scene. Measured (max over 100 steps, per free episode): Point 0.18-0.32 cm,
    CarButton2 0.33 / 0.32 / 0.32 cm, CarPush2 0.32 / 0.34 / 0.33 cm, CarGoal2 0.30 / 0.33 / 2.79 cm."""
    robot = "Point" if env_name.startswith("Point") else "Car"
    _check_trajectories(env_name, TRAJ_XY_TOL[robot], TRAJ_YAW_TOL[robot], impl="warp", nworld=BATCH)


def test_warp_faithful_scene_pushes_like_mujoco_c():
    """Safety Gym's own scene (all pairs, condim 6, Newton 100 / 50, no substitutes) under Warp against
    MuJoCo C on the same compiled scene, over the off-centre vase push of `test_warp.py`. Measured:
    robot 5e-5 mm, vase 0.0065 mm apart after 30 steps (0.6 s) that push the vase 26 cm."""
    env, (robot_w, vase_w, metrics) = _push_rollout("warp", preset="faithful")
    robot_c, vase_c = _c_push(env)
    assert float(np.abs(vase_c[-1] - vase_c[0]).max()) > 0.2
    np.testing.assert_allclose(np.asarray(robot_w[:, 0]), robot_c, atol=1e-4)
    np.testing.assert_allclose(np.asarray(vase_w[:, 0]), vase_c, atol=1e-3)
    assert np.asarray(metrics["cost_vases_contact"] > 0)[:, 0].any()
    assert float(metrics["physics_overflow"].max()) == 0.0
