"""The Point robot (spec §2.1): planar slide-x, slide-y, hinge-z; qpos is simply (x, y, yaw)."""

from __future__ import annotations

import jax

from envs_mjx.robots.base import Robot


def _place(qpos0: jax.Array, xy: jax.Array, yaw: jax.Array) -> jax.Array:
    """The body sits at the origin in the XML, so the slide joints hold the layout xy directly."""
    return qpos0.at[0:2].set(xy).at[2].set(yaw)


POINT = Robot(
    name="Point",
    base_z=0.1,
    original_timestep=0.002,
    place=_place,
    # Newton 4/8: in sustained contact (pressing a button, pushing into a pillar) 2/4 stops short of
    # the converged solve (4.8 cm off SG and 24 of its 85 button-cost steps in MuJoCo C); 4/8 is
    # within 0.6 cm and on every cost step, as 100/50 is, at 1.02x the CPU latency of 2/4
    # (docs/fidelity.md, contact scenarios).
    solver=(("iterations", 4), ("ls_iterations", 8)),
)
