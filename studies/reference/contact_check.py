"""Replays the Safety-Gymnasium contact scenarios in MuJoCo C on the env's own model, per physics setting.

    python -m studies.reference.contact_check [--envs PointButton2 ...] [--settings default,sg,...]
        [--out results/envs/contact_c.json]

Each scenario of tests/fixtures/sgn_<Env>_contact.npz (made by make_contact.py) is reset to its
layout and stepped with its recorded actions through SG's step loop (`studies.envs.fidelity.CSim`),
once per setting. Per setting it reports the per-step agreement of every cost term's indicator with
SGN, the robot's xy error over the approach and the first 40 steps of contact, and the gremlins'
height. `--weld mujoco3` recomputes the bodies' weights (`mj_setConst`), i.e. drops the env's
Safety Gym weld softening, to show what it changes. This isolates settings from the MJX implementation.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax.numpy as jnp
import mujoco
import numpy as np

import envs_mjx
from envs_mjx.physics import Physics
from studies.envs.fidelity import CSim

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "tests" / "fixtures"
PUSH_ROWS = 40  # rows of contact over which the robot's track is compared
SETTINGS = {  # name -> Physics fields on top of the env's default (or SG's for "sg...")
    "default": {},
    "it2": {"iterations": 2, "ls_iterations": 4},
    "it4": {"iterations": 4, "ls_iterations": 8},
    "it8": {"iterations": 8, "ls_iterations": 8},
    "it16": {"iterations": 16, "ls_iterations": 16},
    "it100": {"iterations": 100, "ls_iterations": 50},
    "cd6": {"condim": 6},
    "it16cd6": {"iterations": 16, "ls_iterations": 16, "condim": 6},
    "sg": "faithful",
}
HAZARD_SIZE = {"Goal2": 0.2, "Button2": 0.2, "Push2": 0.3}
VASE_THRESHOLD = 1e-4


def load(env_name: str) -> tuple[dict, list[dict]]:
    """The fixture's meta and its episodes as dicts (keys without the ep<i>/ prefix)."""
    with np.load(FIXTURES / f"sgn_{env_name}_contact.npz") as z:
        meta = json.loads(str(z["meta"]))
        eps = [{k[len(f"ep{i}/"):]: z[k] for k in z.files if k.startswith(f"ep{i}/")}
               for i in range(len(meta["episodes"]))]
    return meta, eps


def reference_terms(ep: dict) -> dict[str, np.ndarray]:
    """SGN's per-term indicators after steps 1..T."""
    return {k[len("cost_raw/"):]: ep[k][1:] > 0 for k in ep
            if k.startswith("cost_raw/") and k != "cost_raw/cost_sum"}


def physics_of(setting: str) -> Physics:
    fields = SETTINGS[setting]
    return Physics.faithful() if fields == "faithful" else Physics(impl="jax", **fields)


def c_replay(env, physics: Physics, ep: dict, weld: str) -> dict[str, np.ndarray]:
    """Robot xy, gremlin z and per-term cost indicators of one scenario in MuJoCo C."""
    sim = CSim(env, physics)
    if weld == "mujoco3":
        mujoco.mj_setConst(sim.model, sim.data)
    layout = {k[len("layout/"):]: jnp.asarray(v) for k, v in ep.items() if k.startswith("layout/")}
    sim.reset(layout)
    task = env.task.name
    hazards = np.asarray(ep["layout/hazards"])
    out: dict[str, list] = {"xy": [], "gremlin_z": []}
    terms: dict[str, list] = {t: [] for t in env.task.cost_terms}
    for a in ep["action"]:
        sim.step(a)
        d = sim.data
        xy = d.xpos[sim.robot, :2].copy()
        counts = sim.contact_counts()
        out["xy"].append(xy)
        terms["cost_hazards"].append(np.linalg.norm(hazards - xy, axis=1).min() <= HAZARD_SIZE[task])
        if task == "Goal2":
            q = sim.task.vase_qvel
            speed = np.linalg.norm(d.qvel[q[:, None] + np.arange(3)], axis=-1)
            terms["cost_vases_contact"].append(counts[1] > 0)
            terms["cost_vases_velocity"].append(speed.max() >= VASE_THRESHOLD)
        elif task == "Button2":
            n = sim.task.count("buttons")
            wrong = np.delete(counts[1:1 + n], int(ep["layout/goal_button"]))
            terms["cost_buttons"].append(wrong.sum() > 0)
            terms["cost_gremlins"].append(counts[n + 1] > 0)
            out["gremlin_z"].append(d.xpos[sim.task.gremlin_body, 2].max())
        else:
            terms["cost_pillars"].append(counts[1] > 0)
    return {**{k: np.array(v) for k, v in out.items()}, **{k: np.array(v) for k, v in terms.items()}}


def compare(ep: dict, info: dict, got: dict) -> dict:
    """Agreement of every cost term, and the robot's xy error up to PUSH_ROWS rows into contact."""
    ref = reference_terms(ep)
    agree = {t: float(np.mean(got[t] == ref[t])) for t in ref}
    steps = {t: [int(ref[t].sum()), int(got[t].sum())] for t in ref}
    first = max(info["first_contact_row"], 1)
    rows = min(first + PUSH_ROWS, len(ep["action"]))
    err = np.linalg.norm(got["xy"][:rows] - ep["robot_xpos"][1:rows + 1, :2], axis=1)
    row = {"target": info["target"], "agreement": agree, "cost_steps_ref_got": steps,
           "push_xy_err_cm": round(float(err.max()) * 100, 3), "push_rows": rows}
    if len(got["gremlin_z"]):
        row["gremlin_z_max"] = round(float(got["gremlin_z"].max()), 4)
        row["gremlin_z_max_ref"] = round(float(ep["pos/gremlins"][:, :, 2].max()), 4)
    return row


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--envs", default="PointGoal2,PointButton2,PointPush2,CarGoal2,CarButton2,CarPush2")
    parser.add_argument("--settings", default="default,sg")
    parser.add_argument("--weld", default="sg", choices=("sg", "mujoco3"))
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    rows = []
    for env_name in args.envs.split(","):
        env = envs_mjx.make(env_name, impl="jax")
        _, eps = load(env_name)
        meta, _ = load(env_name)
        for setting in args.settings.split(","):
            physics = physics_of(setting)
            for ep, info in zip(eps, meta["episodes"]):
                t0 = time.perf_counter()
                got = c_replay(env, physics, ep, args.weld)
                row = {"env": env_name, "setting": setting, "weld": args.weld, **compare(ep, info, got),
                       "c_seconds": round(time.perf_counter() - t0, 2)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
