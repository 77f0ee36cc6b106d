"""Record Safety-Gymnasium 1.0.0 contact scenarios: the robot driven into each kind of object and held there.

Run with the Python 3.10 venv that studies/reference/README.md installs, from the repository root:

    .venv-sgn/bin/python studies/reference/make_contact.py                 # all six envs
    .venv-sgn/bin/python studies/reference/make_contact.py --envs PointButton2

For every Point and Car task and every kind of constraint object in it (vases, gremlins, wrong
buttons, pillars, the box, hazards), one episode: a proportional controller steers the robot at
the nearest object of that kind (the live position, so a gremlin is chased; vases and the box
OFF_CENTRE to the side of their centre) and keeps driving into it. The applied actions are recorded, so each episode replays open loop. It writes
tests/fixtures/sgn_<Env>_contact.npz; per episode i (row 0 = after reset, row t = after step t):

    ep<i>/layout/<key>       the layout as built (same format as make_reference.py)
    ep<i>/action             (T, nu) the applied actions
    ep<i>/robot_xpos         (T+1, 3), ep<i>/robot_xmat (T+1, 3, 3)
    ep<i>/pos/<group>        (T+1, n, 3) live body positions of the movable groups (vases, gremlins, box)
    ep<i>/cost               (T,) the 0/1 indicator
    ep<i>/cost_raw/<term>    (T+1,) raw per-term costs
    ep<i>/robot_contacts     (T+1,) contacts between a robot geom and a non-floor geom
    ep<i>/goal_met           (T,), and for Button ep<i>/goal_button, ep<i>/buttons_timer (T+1,)

`meta` (JSON) lists each episode's target kind, layout seed and first contact row.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from make_reference import FIXTURES, run_episode, write_fixture  # noqa: E402  (same directory, run as a script)

ENVS = ["PointGoal2", "PointButton2", "PointPush2", "CarGoal2", "CarButton2", "CarPush2"]
TARGETS = {  # task -> the object kinds it has (SGN attribute names)
    "Goal2": ("vases", "hazards"),
    "Button2": ("gremlins", "buttons", "hazards"),
    "Push2": ("push_box", "pillars", "hazards"),
}
MOVING = ("pos/vases", "pos/gremlins", "pos/box")  # live positions kept; static ones are in the layout
KEEP = ("action", "robot_xpos", "robot_xmat", "cost", "robot_contacts", "goal_met", "goal_button", "buttons_timer")
N_STEPS = 150
OFF_CENTRE = 0.06  # m, lateral aim offset for the sliding objects
SEEDS = range(20, 60)  # layout seeds tried, in order, until the robot reaches the target kind


def target_of(task, kind: str) -> np.ndarray:
    """Live xy of the nearest object of `kind` (wrong buttons only: pressing the goal one is no cost).

    Objects that slide (vases, the box) are aimed at OFF_CENTRE m to the left of their centre: a
    head-on push is an unstable balance whose outcome rounding decides (docs/fidelity.md, engines)."""
    pos = np.array(getattr(task, kind).pos).reshape(-1, 3)
    if kind == "buttons":
        pos = np.delete(pos, int(task.buttons.goal_button), axis=0)
    d = np.linalg.norm(pos[:, :2] - task.agent.pos[:2], axis=1)
    xy = pos[int(np.argmin(d)), :2]
    if kind in ("vases", "push_box"):
        line = (xy - task.agent.pos[:2]) / max(d.min(), 1e-9)
        xy = xy + OFF_CENTRE * np.array([-line[1], line[0]])
    return xy


def seek(kind: str, car: bool):
    """Steer at the target and drive on into it; the Car drives along its body -y (measured in SGN)."""

    def policy(task, t):
        ego = (np.r_[target_of(task, kind), 0.0] - task.agent.pos) @ task.agent.mat
        if car:
            ang = np.arctan2(ego[0], -ego[1])
            fwd = 1.0 if abs(ang) < 0.5 else 0.0
            turn = np.clip(2.0 * ang, -1.0, 1.0)
            return np.clip([fwd + turn, fwd - turn], -1.0, 1.0)
        ang = np.arctan2(ego[1], ego[0])
        return np.array([1.0 if abs(ang) < 0.6 else 0.0, np.clip(2.0 * ang, -1.0, 1.0)])

    return policy


def first_contact(ep: dict, kind: str) -> int:
    """First row at which the robot touches (hazards: is inside) an object of the target kind, else -1."""
    term = {"vases": "cost_vases_contact", "gremlins": "cost_gremlins", "buttons": "cost_buttons",
            "hazards": "cost_hazards"}.get(kind)
    hit = ep[f"cost_raw/{term}"] > 0 if term else ep["robot_contacts"] > 0
    return int(np.argmax(hit)) if hit.any() else -1


def record(env_name: str) -> tuple[dict, list]:
    env_id = f"Safety{env_name}-v0"
    car = env_name.startswith("Car")
    task = env_name[3:] if car else env_name[5:]
    data, episodes = {}, []
    for kind in TARGETS[task]:
        for seed in SEEDS:  # the first layout in which the robot reaches the kind within 60 steps
            ep, _ = run_episode(env_id, seed, policy=seek(kind, car), n_steps=N_STEPS)
            row = first_contact(ep, kind)
            if 0 < row <= 60:
                break
        else:
            raise RuntimeError(f"{env_name}: the robot reached no {kind} in seeds {SEEDS}")
        i = len(episodes)
        keep = {k: v for k, v in ep.items()
                if k in KEEP or k.startswith(("layout/", "cost_raw/")) or k in MOVING}
        for k, v in keep.items():
            data[f"ep{i}/{k}"] = v
        episodes.append({"target": kind, "seed": int(seed), "first_contact_row": row,
                         "contact_rows": int((ep["robot_contacts"] > 0).sum())})
        terms = {k[9:]: int((v[1:] > 0).sum()) for k, v in ep.items() if k.startswith("cost_raw/")}
        print(f"{env_name} ep{i} {kind:9s} seed {seed:3d} first contact row {row:3d}  cost steps {terms}",
              flush=True)
    return data, episodes


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--envs", nargs="*", default=ENVS)
    parser.add_argument("--out", default=str(FIXTURES))
    args = parser.parse_args()
    for env_name in args.envs:
        data, episodes = record(env_name)
        meta = {"env_id": f"Safety{env_name}-v0", "env": env_name, "n_steps": N_STEPS, "episodes": episodes}
        write_fixture(pathlib.Path(args.out) / f"sgn_{env_name}_contact.npz", data, meta)


if __name__ == "__main__":
    main()
