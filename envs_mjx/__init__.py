"""Safety Gym level-2 navigation tasks as pure-functional MJX environments.

    env = envs_mjx.make("PointGoal2")            # physics options: see envs_mjx.physics.Physics
    env = envs_mjx.make("PointGoal2", preset="fast")   # 0.005 s x 4: faster, drift in docs/fidelity.md
    state = env.reset(jax.random.key(0)); state = env.step(state, action)
"""

from __future__ import annotations

from typing import Any

from envs_mjx.env import AutoReset, Env, State
from envs_mjx.physics import Physics

ROBOTS = ("Point", "Car", "Doggo")
TASKS = ("Goal2", "Button2", "Push2")
ENV_NAMES = tuple(r + t for r in ROBOTS for t in TASKS)  # the one list of task names


def _task(name: str, robot: str = "Point"):
    from envs_mjx.tasks.button import ButtonTask
    from envs_mjx.tasks.goal import GoalTask
    from envs_mjx.tasks.push import PushTask

    if name == "Push2":
        return PushTask(robot)  # the Car's box override (spec §4.3)
    return {"Goal2": GoalTask, "Button2": ButtonTask}[name]()


def _robot(name: str):
    from envs_mjx.robots.car import CAR
    from envs_mjx.robots.doggo import DOGGO
    from envs_mjx.robots.point import POINT

    return {"Point": POINT, "Car": CAR, "Doggo": DOGGO}[name]


def make(name: str, preset: str = "default", nworld: int = 1, **options: Any) -> Env:
    """Builds a named env.

    `preset`: "default" (the robot's original split, Point 0.002 s x 10, with pruned contacts,
    condim 3, Newton 4/8; Car: Newton 12/12, Doggo: 8/8, both condim 6 with an exact broadphase
    cull, see `Robot.solver`), "fast" (timestep >= 0.005 s, Point 0.005 x 4) or "faithful" (SG's
    settings; MuJoCo C only for scenes MJX cannot collide). `options` are `Physics` fields
    (timestep, substeps, solver, impl="jax"|"warp"|"auto", ...) applied on top, or
    `physics=Physics(...)`. `nworld` is how many envs one vmapped call steps: MuJoCo Warp sizes its
    shared contact pool for that many (an undersized pool is reported as `physics_overflow`).
    docs/fidelity.md gives what each setting changes."""
    if name not in ENV_NAMES:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(ENV_NAMES)}")
    from envs_mjx.navigation import NavigationEnv

    robot_name = next(r for r in ROBOTS if name.startswith(r))
    physics = options.pop("physics", None) or Physics.preset(preset)
    physics = physics.replace(**options) if options else physics
    return NavigationEnv(_robot(robot_name), _task(name[len(robot_name):], robot_name), physics, nworld=nworld)


def action_size(name: str) -> int:
    """The action size of a named task, read from its robot's XML without building the scene (which
    tasks can share a policy network)."""
    if name not in ENV_NAMES:
        raise ValueError(f"unknown env {name!r}; valid names: {', '.join(ENV_NAMES)}")
    import mujoco

    robot_name = next(r for r in ROBOTS if name.startswith(r))
    return int(mujoco.MjModel.from_xml_path(str(_robot(robot_name).xml_path)).nu)


__all__ = ["make", "action_size", "ENV_NAMES", "Env", "State", "AutoReset", "Physics"]
