"""Is the Car/Doggo broadphase cull (`Physics.max_geom_pairs`) exact, and what does it save?

    python -m studies.envs.cull_check [--envs CarGoal2,...] [--c-layouts 6] [--c-steps 500]
                                  [--mjx-layouts 8] [--mjx-steps 100] [--out cull.json]

MJX computes every candidate pair of a collision group at every substep and gives each a slot in
the constraint Jacobian; with `max_geom_pairs = k` it keeps the k pairs of each group whose
bounding spheres are nearest. That changes nothing while no group has more than k pairs with
overlapping bounding spheres (a pair whose spheres are apart cannot touch). Two measurements:
- MuJoCo C, the env's own model, random actions: the most overlapping pairs of any group at any
  substep, against k (C itself ignores the setting);
- MJX, the same layouts and actions with the cull and without it: trajectory differences,
  constraint rows, and the rollout time on this machine; and, as the floor those differences are
  read against, the uncut model with its actions moved by 1e-6.
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np
from mujoco.mjx._src import collision_driver

import envs_mjx
from studies.envs.fidelity import CSim, compare_summary, keep_row, mjx_compare

_PLANE_TYPES = {int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_HFIELD)}  # never culled by MJX


def culled_groups(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """MJX's collision groups that the cull applies to: name -> (pairs, 2) geom ids."""
    out = {}
    for key, pairs in collision_driver._geom_groups(model).items():
        if set(int(t) for t in key.types) & _PLANE_TYPES:
            continue
        name = "-".join(mujoco.mjtGeom(int(t)).name.removeprefix("mjGEOM_").lower() for t in key.types)
        out[f"{name} condim {key.condim}"] = np.asarray(pairs)[:, :2]
    return out


def c_overlaps(name: str, layouts: int, steps: int) -> dict[str, dict]:
    """Per culled group: its pair count and the most pairs with overlapping bounding spheres (MuJoCo C)."""
    env = envs_mjx.make(name)
    sim = CSim(env, env.physics)
    m = sim.model
    groups = culled_groups(m)
    worst = dict.fromkeys(groups, 0)

    def count(d):
        for g, pairs in groups.items():
            a, b = pairs[:, 0], pairs[:, 1]
            gap = np.linalg.norm(d.geom_xpos[b] - d.geom_xpos[a], axis=1) - m.geom_rbound[a] - m.geom_rbound[b]
            worst[g] = max(worst[g], int(np.sum(gap <= m.geom_margin[a] + m.geom_margin[b])))

    sim.random_rollouts(range(100, 100 + layouts), steps, count)
    return {g: {"pairs": int(len(p)), "max_overlapping": worst[g]} for g, p in groups.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="CarGoal2,CarButton2,CarPush2,DoggoGoal2,DoggoButton2,DoggoPush2")
    p.add_argument("--c-layouts", type=int, default=6)
    p.add_argument("--c-steps", type=int, default=500)
    p.add_argument("--mjx-layouts", type=int, default=8)
    p.add_argument("--mjx-steps", type=int, default=100, help="0: skip the MJX comparison")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    rows = []
    for name in args.envs.split(","):
        k = envs_mjx.make(name).physics.max_geom_pairs
        row = {"env": name, "max_geom_pairs": k, "c_groups": c_overlaps(name, args.c_layouts, args.c_steps)}
        row["c_worst_overlapping"] = max((g["max_overlapping"] for g in row["c_groups"].values()), default=0)
        row["exact_on_these_rollouts"] = k < 0 or row["c_worst_overlapping"] <= k
        print(f"{name}: cull {k}, most overlapping pairs in one group (C) {row['c_worst_overlapping']}", flush=True)
        line = None  # the MJX comparison's line, where it runs
        if args.mjx_steps:
            # The default (culled) model against the uncut one, which also sets the rounding floor.
            row["mjx"] = mjx_compare(name, args.mjx_layouts, args.mjx_steps, {}, {"max_geom_pairs": -1},
                                     ("culled", "full"))
            r = row["mjx"]
            line = f"  MJX: rows {r['full']['constraint_rows']} -> {r['culled']['constraint_rows']}, " + compare_summary(r)
        keep_row(args.out, "studies.envs.cull_check", args, rows, row, line)


if __name__ == "__main__":
    main()
