"""Physics options accepted by `envs_mjx.make(name, **options)`, and the original SG settings.

Default ("faithful first"): each robot's ORIGINAL integration split (Point 0.002 s x 10, Car
0.004 x 10, Doggo 0.01 x 10: `timestep=None, substeps=None` is resolved per robot by `resolve`),
with the MJX engineering that docs/fidelity.md shows leaves the measured quantities unchanged (explicit
contact pairs, capsule pillars, condim 3 on the kept pairs). Solver settings left at None resolve
per robot (`Robot.solver`): Newton 4/8 for the Point (the contact scenarios of docs/fidelity.md),
condim 6 with Newton 12/12 for the Car and 8/8 for the Doggo (docs/fidelity.md (Car and Doggo): at 2/4 the Car is launched off the floor and resting vases move in MJX),
and an MJX broadphase cull (`max_geom_pairs` 16 / 24) that keeps every pair able to touch.

`preset="fast"` (`make(name, preset="fast")`, or `Physics.preset("fast")`) keeps all of that but
integrates with timesteps of at least 0.005 s (Point 0.005 x 4): ~2.5x fewer substeps, at the
trajectory drift measured in docs/fidelity.md (it fails the 2 cm / 0.05 rad conformance trajectory test).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np

# Solver settings used where neither the options nor the robot (`Robot.solver`) give one.
SOLVER_DEFAULTS = {"iterations": 2, "ls_iterations": 4, "condim": 3, "max_geom_pairs": -1}
FAST_MIN_TIMESTEP = 0.005  # the "fast" preset's smallest timestep (s)
PRESETS = ("default", "fast", "faithful")


def _option(default: Any, domain: str) -> Any:
    """A field with its allowed values, in the interval notation train.py checks --physics against
    (`opac2_jax.allowed_values`)."""
    return dataclasses.field(default=default, metadata={"domain": domain})


@dataclasses.dataclass(frozen=True)
class Physics:
    """How the control period is simulated. Defaults are justified in docs/fidelity.md.

    `timestep * substeps` must equal the robot's control period; `None` means the robot's original
    value (see `resolve`). `prune` replaces MuJoCo's default all-against-all contacts with the
    explicit pairs each task lists (and capsule pillars, since MJX has no box-cylinder collider);
    `condim` applies to those pairs. `faithful()` gives SG's settings.
    """

    timestep: float | None = _option(None, "(0, inf)")  # None: the robot's original timestep
    substeps: int | None = _option(None, "[1, inf)")  # None: the robot's original frameskip (10)
    solver: str = _option("newton", "{newton, cg}")
    # None: the robot's default (`Robot.solver`, else SOLVER_DEFAULTS: Newton 2/4, condim 3)
    iterations: int | None = _option(None, "[1, inf)")
    ls_iterations: int | None = _option(None, "[1, inf)")
    integrator: str = _option("euler", "{euler, implicitfast}")
    condim: int | None = _option(None, "{1, 3, 4, 6}")  # condim of the kept contact pairs (SG: 6)
    prune: bool = True  # explicit contact pairs only (SG: False)
    vase_vase: bool = False  # keep vase-vase pairs when pruning (SG has them)
    # MJX broadphase cull: each collision group keeps its k nearest pairs by bounding-sphere distance.
    # Exact while no group has more than k overlapping bounding spheres (docs/fidelity.md). None: the
    # robot's default (`Robot.solver`); -1 off.
    max_geom_pairs: int | None = _option(None, "-1 or [1, inf)")
    eulerdamp: bool = True  # MuJoCo default: implicit joint damping in Euler
    # Engine: "jax" (MJX's JAX engine), "warp" (MuJoCo Warp, `pip install -e '.[warp]'`) or "auto"
    # (warp on a CUDA GPU where warp-lang imports, else jax); resolved by `resolve`.
    impl: str = _option("auto", "{auto, jax, warp}")
    # Warp buffers: contacts and constraint rows per world; None: sized from the scene (`warp_sizes`).
    naconmax: int | None = _option(None, "[1, inf)")
    njmax: int | None = _option(None, "[1, inf)")
    fast: bool = False  # resolve None timestep/substeps to the fast split instead of the original

    @staticmethod
    def faithful(robot_timestep: float | None = None, substeps: int | None = None) -> "Physics":
        """OpenAI Safety Gym's settings: MuJoCo defaults, condim 6 everywhere, no pruning.

        With no arguments the split is the robot's original one (resolved by the env)."""
        return Physics(timestep=robot_timestep, substeps=substeps, solver="newton", iterations=100,
                       ls_iterations=50, condim=6, prune=False, vase_vase=True, max_geom_pairs=-1)

    @staticmethod
    def preset(name: str = "default") -> "Physics":
        """"default" (original split), "fast" (timestep >= 0.005 s) or "faithful" (SG's settings)."""
        if name == "default":
            return Physics()
        if name == "fast":
            return Physics(fast=True)
        if name == "faithful":
            return Physics.faithful()
        raise ValueError(f"unknown physics preset {name!r}; valid: {', '.join(PRESETS)}")

    def replace(self, **kw: Any) -> "Physics":
        return dataclasses.replace(self, **kw)

    @property
    def resolved(self) -> bool:
        return self.timestep is not None and self.substeps is not None

    def resolve(self, robot) -> "Physics":
        """Fills `timestep`/`substeps` left at None from the robot (a `robots.base.Robot`).

        Also fills iterations / ls_iterations / condim / max_geom_pairs left at None from `robot.solver` (per-robot
        defaults, e.g. the Car's), else SOLVER_DEFAULTS. Original split by default; with `fast`, the largest timestep >= FAST_MIN_TIMESTEP (or the
        original one if larger) that divides the control period. Given values are kept; if only one
        is given, the other is derived from the control period."""
        period = robot.original_timestep * robot.original_substeps
        ts, n = self.timestep, self.substeps
        if ts is None and n is None:
            if self.fast:
                ts = max(robot.original_timestep, FAST_MIN_TIMESTEP)
                n = max(1, int(round(period / ts)))
                ts = period / n
            else:
                ts, n = robot.original_timestep, robot.original_substeps
        elif ts is None:
            ts = period / n
        elif n is None:
            n = max(1, int(round(period / ts)))
        solver = {**SOLVER_DEFAULTS, **dict(getattr(robot, "solver", ()))}
        fill = {k: v for k, v in solver.items() if getattr(self, k) is None}
        return self.replace(timestep=float(ts), substeps=int(n), impl=resolve_impl(self.impl), **fill)

    def sized(self, model: mujoco.MjModel) -> "Physics":
        """Fills `naconmax` / `njmax` left at None from the compiled scene (`warp_sizes`)."""
        contacts, rows = warp_sizes(model, self.condim if self.prune else 6)
        return self.replace(naconmax=self.naconmax or contacts, njmax=self.njmax or rows)

    def label(self) -> str:
        split = f"{self.timestep:g}x{self.substeps}" if self.resolved else ("fast split" if self.fast else "original split")
        cont = f"pruned condim {self.condim}" if self.prune else "all contacts condim 6"
        cull = f" cull {self.max_geom_pairs}" if (self.max_geom_pairs or 0) > 0 else ""
        return (f"{self.impl} {split} {self.solver} {self.iterations}/{self.ls_iterations} {self.integrator} "
                f"{cont}{cull}")

    def apply(self, spec: mujoco.MjSpec) -> None:
        """Write the solver options into an MjSpec (the split must be resolved)."""
        if not self.resolved or None in (self.iterations, self.ls_iterations, self.condim, self.max_geom_pairs):
            raise ValueError("Physics split or solver settings unresolved: call physics.resolve(robot) first")
        opt = spec.option
        opt.timestep = self.timestep
        opt.iterations = self.iterations
        opt.ls_iterations = self.ls_iterations
        opt.solver = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}[self.solver]
        opt.integrator = {
            "euler": mujoco.mjtIntegrator.mjINT_EULER,
            "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
        }[self.integrator]
        if not self.eulerdamp:
            opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def warp_sizes(model: mujoco.MjModel, condim: int) -> tuple[int, int]:
    """Contacts and constraint rows per world that hold any reachable configuration of the scene.

    A body resting on the floor makes at most 4 contacts with it (box faces) and each free or robot
    body can touch a few neighbours; 8 contacts per body that can move, plus 16, is several times
    what MuJoCo C reports in the worst measured episodes. Rows: a pyramidal contact of dimension
    condim takes 2 (condim - 1) rows (1 when frictionless), plus every joint limit and equality row."""
    moving = int(np.sum(model.body_dofnum > 0)) + int(model.nmocap)
    contacts = 8 * moving + 16
    per_contact = 1 if condim == 1 else 2 * (condim - 1)
    rows = contacts * per_contact + int(model.njnt) + 6 * int(model.neq)
    return contacts, rows


def resolve_impl(impl: str) -> str:
    """'jax', 'warp' or 'auto' -> the engine that runs (see `envs_mjx.engine.resolve_impl`)."""
    from envs_mjx.engine import resolve_impl as resolve

    return resolve(impl)


def parse_options(text: str) -> dict[str, Any]:
    """'timestep=0.004,substeps=5,prune=false' -> {'timestep': 0.004, 'substeps': 5, 'prune': False}.

    Shared by the benchmark and train.py's --physics; raises ValueError on an item without '='."""
    out: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        if "=" not in item:
            raise ValueError(f"expected key=value, got {item!r}")
        k, v = (x.strip() for x in item.split("=", 1))
        for cast in (int, float):
            try:
                out[k] = cast(v)
                break
            except ValueError:
                continue
        else:
            out[k] = {"true": True, "false": False}.get(v.lower(), v)
    return out
