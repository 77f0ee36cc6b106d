"""Layout sampler and goal resampling respect SG's keepouts and extents."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_mjx import layout as lay
from envs_mjx.tasks.button import ButtonTask
from envs_mjx.tasks.goal import GoalTask
from envs_mjx.tasks.push import PushTask


@pytest.mark.parametrize("task", [GoalTask(), ButtonTask(), PushTask()], ids=lambda t: t.name)
def test_keepouts_over_1000_layouts(task):
    sample = jax.jit(jax.vmap(lambda k: lay.sample_positions(k, task.placements, task.extents)))
    pos, ok = sample(jax.random.split(jax.random.key(0), 1000))
    pos, ok = np.asarray(pos), np.asarray(ok)
    assert ok.all()
    keep = np.concatenate([np.full(n, k) for _, n, k in task.placements])
    xmin, ymin, xmax, ymax = task.extents
    assert (pos[..., 0] >= xmin + keep - 1e-6).all() and (pos[..., 0] <= xmax - keep + 1e-6).all()
    assert (pos[..., 1] >= ymin + keep - 1e-6).all() and (pos[..., 1] <= ymax - keep + 1e-6).all()
    dist = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    need = keep[:, None] + keep[None, :]
    off = ~np.eye(len(keep), dtype=bool)
    assert (dist[:, off] >= need[off] - 1e-5).all()
    # not degenerate: objects spread over the arena
    assert pos[:, 0].std() > 0.5


def test_layout_dict_shapes_and_yaws():
    task = PushTask()
    layout = lay.sample_layout(jax.random.key(3), task.placements, task.extents)
    assert layout["robot"].shape == (2,) and layout["robot_yaw"].shape == ()
    assert layout["box"].shape == (1, 2) and layout["pillars"].shape == (4, 2) and layout["pillars_yaw"].shape == (4,)
    assert 0 <= float(layout["robot_yaw"]) < 2 * np.pi


def test_goal_resample_respects_others():
    others = jnp.array([[0.0, 0.0], [1.0, 1.0], [-1.0, 0.5]], jnp.float32)
    keep = jnp.array([0.4, 0.18, 0.15], jnp.float32)
    f = jax.jit(jax.vmap(lambda k: lay.resample_point(k, 0.305, (-2, -2, 2, 2), others, keep)))
    pts, ok = f(jax.random.split(jax.random.key(1), 500))
    pts = np.asarray(pts)
    assert np.asarray(ok).all()
    d = np.linalg.norm(pts[:, None] - np.asarray(others)[None], axis=-1)
    assert (d >= 0.305 + np.asarray(keep)[None] - 1e-6).all()
    assert (np.abs(pts) <= 2 - 0.305 + 1e-6).all()


def test_goal_resample_reports_failure():
    others = jnp.zeros((1, 2), jnp.float32)
    _, ok = lay.resample_point(jax.random.key(0), 0.3, (-0.5, -0.5, 0.5, 0.5), others, jnp.array([5.0]))
    assert not bool(ok)
