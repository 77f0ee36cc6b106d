"""The Doggo robot (spec §2.3): Safety Gym's original full-scale quadruped, 12 torque motors."""

from __future__ import annotations

from envs_mjx.robots.base import BASE_SENSORS, Robot
from envs_mjx.robots.car import place_free

LEGS = (1, 2, 3, 4)
# Actuator (and hinge sensor) order of the XML: hip z 1-4, hip y 1-4, ankle 1-4.
JOINTS = tuple(f"hip_{i}_z" for i in LEGS) + tuple(f"hip_{i}_y" for i in LEGS) + tuple(f"ankle_{i}" for i in LEGS)
TOUCH = tuple(f"touch_ankle_{i}{s}" for i in LEGS for s in "ab")
TORSO = ("robot", "robot2")
LEG_GEOMS = tuple(f"{part}_{i}" for i in LEGS for part in ("aux", "hip", "ankle"))

DOGGO = Robot(
    name="Doggo",
    base_z=0.22,
    original_timestep=0.01,
    place=place_free,
    sensors=BASE_SENSORS + TOUCH + tuple(f"jointpos_{j}" for j in JOINTS) + tuple(f"jointvel_{j}" for j in JOINTS),
    floor_geoms=TORSO + LEG_GEOMS,
    proxies=tuple((g, f"{g}_proxy") for g in TORSO),
    # At Newton 2/4 / condim 3 the resting vases bounce in MJX at this 0.01 s timestep (summed vase
    # speed up to ~40 m/s at zero action: a vase-velocity cost on ~99 % of steps); 8/8 / condim 6 has
    # none and reproduces SG's settings in MuJoCo C (0.7 / 0.0 cm at 100 steps). docs/fidelity.md (Car and Doggo).
    # MJX keeps the 24 nearest pairs of each collision group (e.g. 24 of the 140 leg-capsule/vase
    # pairs): at most 13 ever have overlapping bounding spheres in the three Doggo scenes, so no
    # contact is lost, and the rows of DoggoGoal2 fall from 3,513 to 1,193 (docs/fidelity.md, broadphase cull).
    solver=(("iterations", 8), ("ls_iterations", 8), ("condim", 6), ("max_geom_pairs", 24)),
)
