"""The Car robot (spec §2.2): a free-joint chassis on two driven wheels and a ball-joint caster."""

from __future__ import annotations

import jax

from envs_mjx.robots.base import BASE_SENSORS, Robot, yaw_quat


def place_free(qpos0: jax.Array, xy: jax.Array, yaw: jax.Array) -> jax.Array:
    """Root free joint first in qpos (x, y, z, quat): layout xy, the XML's z, yaw about +z."""
    return qpos0.at[0:2].set(xy).at[3:7].set(yaw_quat(yaw))


WHEELS = ("left", "right")

CAR = Robot(
    name="Car",
    base_z=0.1,
    original_timestep=0.004,
    place=place_free,
    sensors=BASE_SENSORS + ("ballangvel_rear", "ballquat_rear"),
    # everything may touch the floor (chassis boxes only when the car tips over)
    floor_geoms=("robot", "back_bumper", "back_connector", "front_bumper", "front_connector") + WHEELS + ("rear",),
    proxies=tuple((w, f"{w}_proxy") for w in WHEELS),
    # Newton 2/4 launches the car off the floor (z up to 0.3-0.95 m) and, in MJX float32, moves
    # resting vases (spurious vase-velocity cost on 99.7 % of steps). With condim-6 pairs, 8/8 is
    # enough in the CarGoal2 scene, but the Button2/Push2 scenes (gremlins, buttons, the box in the
    # same global solve) need 12/12 to reproduce SG's own settings in MuJoCo C (0.33 cm vs 5.4 cm
    # at 8/8; 16/16 and 32/32 identical to 12/12). See docs/fidelity.md (Car and Doggo).
    # MJX keeps the 16 nearest pairs of each collision group (e.g. 16 of the 70 chassis-box/vase
    # pairs): at most 9 ever have overlapping bounding spheres in the three Car scenes, so no contact
    # is lost, and the constraint rows of CarGoal2 fall from 3,570 to 1,410 (docs/fidelity.md, broadphase cull).
    solver=(("iterations", 12), ("ls_iterations", 12), ("condim", 6), ("max_geom_pairs", 16)),
)
