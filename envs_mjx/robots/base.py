"""What the scene and env need to know about a robot, independent of the task."""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Callable, Optional

import jax
import jax.numpy as jnp

BASE_SENSORS = ("accelerometer", "velocimeter", "gyro", "magnetometer")


@dataclasses.dataclass(frozen=True)
class Robot:
    """A robot model and its Safety Gym conventions (root body `robot`, sensors on site `robot`)."""

    name: str
    base_z: float  # root body height in the XML (layout z)
    original_timestep: float  # physics dt of the SG XML
    # Writes layout xy and yaw into a copy of qpos0; qpos0 comes from the compiled model.
    place: Callable[[jax.Array, jax.Array, jax.Array], jax.Array]
    xml_path: Optional[pathlib.Path] = None  # None: <name, lower case>.xml beside this module
    original_substeps: int = 10  # SG frameskip (10 for every robot)
    sensors: tuple[str, ...] = BASE_SENSORS  # observed sensors (name == obs key); SG's transforms are
    # applied by sensor type: hinge jointpos -> (sin, cos), ballquat -> 3x3 rotation matrix, row-major
    keepout: float = 0.4  # SG robot_keepout, never overridden
    # Contact pairs when pruning (scene.build_model): robot geoms paired with the floor, and MJX
    # stand-ins (original geom, proxy geom) used in place of a geom for pairs MJX cannot collide
    # (cylinder-box). Proxy geoms are never paired otherwise and have contype = conaffinity = 0.
    floor_geoms: tuple[str, ...] = ()
    proxies: tuple[tuple[str, str], ...] = ()
    # Per-robot solver defaults that `Physics.resolve` uses for fields left at None, as (field, value)
    # pairs of iterations / ls_iterations / condim / max_geom_pairs; () = physics.SOLVER_DEFAULTS
    # (Newton 2/4, condim 3, no broadphase cull).
    solver: tuple[tuple[str, int], ...] = ()

    def __post_init__(self) -> None:
        if self.xml_path is None:  # every robot's MJCF lies beside this module, named for it
            object.__setattr__(self, "xml_path", pathlib.Path(__file__).with_name(f"{self.name.lower()}.xml"))

    @property
    def control_dt(self) -> float:
        return self.original_timestep * self.original_substeps


def yaw_quat(yaw: jax.Array) -> jax.Array:
    """Quaternion (w, x, y, z) of a rotation by `yaw` about +z."""
    half = 0.5 * yaw
    return jnp.stack([jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.sin(half)], axis=-1)
