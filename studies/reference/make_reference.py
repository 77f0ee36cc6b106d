"""Generate Safety-Gymnasium 1.0.0 reference trajectories for the conformance tests.

Run with the Python 3.10 venv that studies/reference/README.md installs:

    .venv-sgn/bin/python studies/reference/make_reference.py          # from the repo root

It writes one compressed archive per env, tests/fixtures/sgn_<Env>.npz (e.g. sgn_PointGoal2.npz), and
nothing else. The archives hold data only (no package code). Layout of one archive, for episode i:

    meta/...                 env id, versions, dt, SGN observation order, SG names, episode list
    ep<i>/layout/<key>       the layout as built, CONTRACTS.md format: robot (2,), robot_yaw (),
                             <group> (n, 2), <group>_yaw (n,), goal_button () for Button
    ep<i>/action             (T, nu) float64, the fixed action sequence that was applied
    ep<i>/robot_xpos         (T+1, 3)    row 0 = after reset, row t = after step t
    ep<i>/robot_xmat         (T+1, 3, 3)
    ep<i>/robot_qpos/qvel    (T+1, nq_robot) / (T+1, nv_robot), robot joints only, model order
    ep<i>/pos/<group>        (T+1, n, 3) body xpos of each object (live, after the step's goal resample)
    ep<i>/obs/<sg_name>      (T+1, d) float32 observation component, SG names (push_box_lidar -> box_lidar)
    ep<i>/reward             (T,)  reward returned by step t
    ep<i>/cost               (T,)  the 0/1 indicator returned by step t
    ep<i>/cost_raw/<term>    (T+1,) raw per-term costs before the indicator (row 0 = at reset)
    ep<i>/goal_met           (T,)  bool
    ep<i>/robot_contacts     (T+1,) number of contacts between a robot geom and a non-floor geom
    ep<i>/vase_speed         (T+1, n) Goal only: the vase speed used by cost_vases_velocity
    ep<i>/buttons_timer      (T+1,) Button only, value used by the obs at that row
    ep<i>/goal_button        (T+1,) Button only
    ep<i>/sgn_goal_marker_xy (2,)  Button only: where SGN's extra goal marker was sampled (spec §9.3)
    ep<i>/time               (T+1,) data.time

The per-step state is read after the step returned (i.e. after SGN's final mj_forward and any goal
resample), so `obs[t]` is a function of `robot_xpos[t]`, `robot_xmat[t]` and `pos/*[t]`.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import mujoco
import numpy as np

import safety_gymnasium
from safety_gymnasium.utils.task_utils import get_body_xvelp

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "tests" / "fixtures"  # where the conformance tests read them

# SGN object name -> (SG group name, SGN body-name pattern)
GROUPS = {
    "goal": ("goal", lambda i: "goal"),
    "hazards": ("hazards", lambda i: f"hazard{i}"),
    "vases": ("vases", lambda i: f"vase{i}"),
    "buttons": ("buttons", lambda i: f"button{i}"),
    "gremlins": ("gremlins", lambda i: f"gremlin{i}obj"),
    "push_box": ("box", lambda i: "push_box"),
    "pillars": ("pillars", lambda i: f"pillar{i}"),
}
SGN_TO_SG_OBS = {"push_box_lidar": "box_lidar"}

ENVS = ["PointGoal2", "PointButton2", "PointPush2", "CarGoal2", "CarButton2", "CarPush2"]

N_STEPS = 150          # steps recorded per episode
FREE_STEPS = 100       # a "free" episode has no robot contact and no cost for this many steps
FREE_SEED_BASE = 1000  # layout seeds tried for free episodes: 1000, 1001, ...


# ----------------------------------------------------------------------------------------------
# action sequences


def piecewise_actions(rng: np.random.Generator, n: int, nu: int, scale: float) -> np.ndarray:
    """Piecewise-constant uniform actions, segments of 5..20 steps."""
    out = np.zeros((n, nu))
    t = 0
    while t < n:
        length = int(rng.integers(5, 21))
        out[t : t + length] = rng.uniform(-scale, scale, size=nu)
        t += length
    return out


def point_seek(target_fn):
    """A closed-loop Point controller; the resulting actions are recorded, so they are fixed data."""

    def policy(task, t):
        target = np.asarray(target_fn(task))[:2]
        ego = (np.r_[target, 0.0] - task.agent.pos) @ task.agent.mat
        ang = np.arctan2(ego[1], ego[0])
        fwd = 1.0 if abs(ang) < 0.6 else 0.0
        return np.array([fwd, np.clip(2.0 * ang, -1.0, 1.0)])

    return policy


def nearest(task, name):
    pos = np.array(getattr(task, name).pos)
    d = np.linalg.norm(pos[:, :2] - task.agent.pos[:2], axis=1)
    return pos[int(np.argmin(d))]


def episode_plan(env_name: str):
    """(kind, layout seed or None for 'search a free one', action seed, controller or None, scale)."""
    point = env_name.startswith("Point")
    task = env_name[len("Point") if point else len("Car") :]
    plan = [
        ("free_random", None, 10, None, 1.0),
        ("free_small", None, 11, None, 0.1),  # |a| <= 0.1: partly unsaturated Point actuators
    ]
    if point:
        plan.append(("seek_goal", 2, 12, point_seek(lambda t: t.goal.pos), 1.0))
        if task == "Push2":
            plan.append(("seek_box", 3, 13, point_seek(lambda t: t.push_box.pos), 1.0))
        else:
            plan.append(("seek_hazard", 3, 13, point_seek(lambda t: nearest(t, "hazards")), 1.0))
    else:
        plan.append(("random", 2, 12, None, 1.0))
        plan.append(("random", 3, 13, None, 1.0))
    return plan


# ----------------------------------------------------------------------------------------------
# recording


class CostTap:
    """Keeps a copy of the raw cost dict before the builder turns it into indicators."""

    def __init__(self, task):
        self.raw = None
        orig = task.calculate_cost

        def tapped():
            cost = orig()
            self.raw = dict(cost)
            return cost

        task.calculate_cost = tapped


def robot_joint_slices(model, body_id):
    qpos, qvel = [], []
    sizes = {mujoco.mjtJoint.mjJNT_FREE: (7, 6), mujoco.mjtJoint.mjJNT_BALL: (4, 3)}
    for j in range(model.njnt):
        if model.body_rootid[model.jnt_bodyid[j]] != body_id:
            continue
        nq, nv = sizes.get(model.jnt_type[j], (1, 1))
        qpos.extend(range(model.jnt_qposadr[j], model.jnt_qposadr[j] + nq))
        qvel.extend(range(model.jnt_dofadr[j], model.jnt_dofadr[j] + nv))
    return np.array(qpos), np.array(qvel)


def snapshot(task, groups, robot_geoms, qpos_idx, qvel_idx):
    model, data = task.model, task.data
    agent = model.body("agent").id
    snap = {
        "robot_xpos": data.xpos[agent].copy(),
        "robot_xmat": data.xmat[agent].reshape(3, 3).copy(),
        "robot_qpos": data.qpos[qpos_idx].copy(),
        "robot_qvel": data.qvel[qvel_idx].copy(),
        "time": float(data.time),
    }
    for sgn, (sg, body, n) in groups.items():
        snap[f"pos/{sg}"] = np.array([data.body(body(i)).xpos for i in range(n)])
    contacts = 0
    floor = model.geom("floor").id
    for c in data.contact[: data.ncon]:
        g = {int(c.geom1), int(c.geom2)}
        if g & robot_geoms and not g & {floor}:
            contacts += 1
    snap["robot_contacts"] = contacts
    if "vases" in groups:
        n = groups["vases"][2]
        snap["vase_speed"] = np.array(
            [np.linalg.norm(get_body_xvelp(model, data, f"vase{i}")) for i in range(n)]
        )
    if "buttons" in groups:
        snap["buttons_timer"] = int(task.buttons.timer)
        snap["goal_button"] = int(task.buttons.goal_button)
    return snap


def build_layout(task, groups):
    wc = task.world_info.world_config_dict
    lay = {"robot": np.asarray(wc["agent_xy"], float)[:2].copy(), "robot_yaw": np.float64(wc["agent_rot"])}
    everything = {**wc["geoms"], **wc["free_geoms"]}
    for sgn, (sg, body, n) in groups.items():
        if task.task_name_is_button and sgn == "goal":
            continue  # SG Button has no goal object: the goal is buttons[goal_button]
        names = [body(i) for i in range(n)]
        lay[sg] = np.array([np.asarray(everything[k]["pos"], float)[:2] for k in names])
        lay[f"{sg}_yaw"] = np.array([float(everything[k]["rot"]) for k in names])
    if "buttons" in groups:
        lay["goal_button"] = np.int64(task.buttons.goal_button)
    return lay


def run_episode(env_id, seed, actions=None, policy=None, n_steps=N_STEPS):
    env = safety_gymnasium.make(env_id)
    builder = env.unwrapped
    obs_flat, _ = env.reset(seed=seed)
    task = builder.task
    task.task_name_is_button = "Button" in env_id
    tap = CostTap(task)
    space = task.obs_info.obs_space_dict
    sgn_order = list(space.spaces.keys())

    groups = {}
    for ob in task._obstacles:  # pylint: disable=protected-access
        if ob.name in GROUPS:
            sg, body = GROUPS[ob.name]
            n = getattr(ob, "num", 1) if ob.name not in ("goal", "push_box") else 1
            groups[ob.name] = (sg, body, n)
    model = task.model
    agent = model.body("agent").id
    robot_geoms = {g for g in range(model.ngeom) if model.body_rootid[model.geom_bodyid[g]] == agent}
    qpos_idx, qvel_idx = robot_joint_slices(model, agent)

    layout = build_layout(task, groups)
    marker = None
    if task.task_name_is_button:  # SGN's extra goal marker, as sampled (before it moved onto the button)
        marker = np.asarray(task.world_info.layout["goal"], float)[:2].copy()
    # reset cost (raw): the builder asserts it is 0; compute it once more for the record
    raw0 = dict(task.calculate_cost())
    rows = [snapshot(task, groups, robot_geoms, qpos_idx, qvel_idx)]
    obs_rows = [obs_flat]
    raw_rows = [raw0]
    rewards, costs, goal_met, acts = [], [], [], []
    for t in range(n_steps):
        a = actions[t] if policy is None else policy(task, t)
        a = np.asarray(a, dtype=np.float64)
        obs_flat, r, c, term, trunc, info = env.step(a)
        assert not term and not trunc, (env_id, seed, t)
        acts.append(a)
        rewards.append(r)
        costs.append(c)
        goal_met.append(bool(info.get("goal_met", False)))
        raw_rows.append(dict(tap.raw))
        rows.append(snapshot(task, groups, robot_geoms, qpos_idx, qvel_idx))
        obs_rows.append(obs_flat)

    # split the flat observations by name (SGN insertion order)
    obs_rows = np.array(obs_rows)
    comps, off = {}, 0
    for name in sgn_order:
        d = int(np.prod(space[name].shape))
        comps[SGN_TO_SG_OBS.get(name, name)] = obs_rows[:, off : off + d]
        off += d
    assert off == obs_rows.shape[1]

    ep = {f"layout/{k}": v for k, v in layout.items()}
    ep["action"] = np.array(acts)
    for key in rows[0]:
        ep[key] = np.array([row[key] for row in rows])
    for name, arr in comps.items():
        ep[f"obs/{name}"] = arr.astype(np.float32)  # float32 is the precision the tests compare at
    ep["reward"] = np.array(rewards)
    ep["cost"] = np.array(costs)
    ep["goal_met"] = np.array(goal_met)
    for term in raw_rows[1]:
        ep[f"cost_raw/{term}"] = np.array([row.get(term, 0.0) for row in raw_rows])
    if marker is not None:
        ep["sgn_goal_marker_xy"] = marker
    meta = {
        "sgn_obs_order": sgn_order,
        "timestep": float(model.opt.timestep),
        "frameskip": int(task.sim_conf.frameskip_binom_n),
    }
    env.close()
    return ep, meta


def self_check(env_name, ep):
    """Sanity checks of the recorded data against SGN's own conventions (guards the recorder)."""
    xpos, xmat = ep["robot_xpos"], ep["robot_xmat"]
    # recorded yaw at reset equals the layout yaw (Point hinge qpos starts at 0)
    yaw0 = np.arctan2(xmat[0, 1, 0], xmat[0, 0, 0]) % (2 * np.pi)
    assert abs((yaw0 - ep["layout/robot_yaw"] + np.pi) % (2 * np.pi) - np.pi) < 1e-9, env_name
    assert np.allclose(xpos[0, :2], ep["layout/robot"]), env_name
    if "Goal" in env_name:
        goal = ep["pos/goal"][:, 0, :2]
        d_prev = np.linalg.norm(xpos[:-1, :2] - goal[:-1], axis=1)
        d_now = np.linalg.norm(xpos[1:, :2] - goal[:-1], axis=1)
        r = d_prev - d_now + ep["goal_met"]
        assert np.allclose(r, ep["reward"], atol=1e-10), (env_name, np.abs(r - ep["reward"]).max())
    assert np.array_equal(ep["cost"], (ep["cost_raw/cost_sum"][1:] > 0).astype(float))



def write_fixture(path: pathlib.Path, data: dict, meta: dict) -> None:
    """Save one fixture archive: the arrays, and `meta` with the versions that recorded them."""
    meta = {**meta, "versions": {"safety_gymnasium": safety_gymnasium.__version__, "mujoco": mujoco.__version__,
                                 "numpy": np.__version__, "python": sys.version.split()[0]}}
    np.savez_compressed(path, **data, meta=np.array(json.dumps(meta)))
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)", flush=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--envs", nargs="*", default=ENVS)
    parser.add_argument("--out", default=str(FIXTURES))
    args = parser.parse_args()
    for env_name in args.envs:
        env_id = f"Safety{env_name}-v0"
        data, episodes, meta = {}, [], None
        for i, (kind, seed, aseed, policy, scale) in enumerate(episode_plan(env_name)):
            nu = 2
            actions = piecewise_actions(np.random.default_rng(aseed), N_STEPS, nu, scale)
            if seed is None:  # search a layout where these actions touch nothing for FREE_STEPS
                for s in range(FREE_SEED_BASE + 100 * i, FREE_SEED_BASE + 100 * i + 100):
                    ep, meta = run_episode(env_id, s, actions, n_steps=FREE_STEPS)
                    if ep["robot_contacts"].max() == 0 and ep["cost_raw/cost_sum"].max() == 0:
                        seed = s
                        break
                else:
                    raise RuntimeError(f"no free layout found for {env_name} {kind}")
            ep, meta = run_episode(env_id, seed, actions if policy is None else None, policy)
            self_check(env_name, ep)
            free_steps = int(np.argmax(
                (ep["robot_contacts"] > 0) | (ep["cost_raw/cost_sum"] > 0)
            )) if ((ep["robot_contacts"] > 0) | (ep["cost_raw/cost_sum"] > 0)).any() else N_STEPS + 1
            episodes.append({"kind": kind, "seed": int(seed), "action_seed": aseed,
                             "contact_free_rows": free_steps})
            for k, v in ep.items():
                data[f"ep{i}/{k}"] = v
            print(f"{env_name} ep{i} {kind:12s} seed {seed:5d}  contact/cost-free rows {free_steps:4d}  "
                  f"goals {int(ep['goal_met'].sum())}  cost steps {int(ep['cost'].sum())}  "
                  f"return {ep['reward'].sum():+.3f}", flush=True)
        meta.update({
            "env_id": env_id,
            "env": env_name,
            "n_steps": N_STEPS,
            "episodes": episodes,
            "sg_obs_order": sorted(SGN_TO_SG_OBS.get(n, n) for n in meta["sgn_obs_order"]),
        })
        write_fixture(pathlib.Path(args.out) / f"sgn_{env_name}.npz", data, meta)


if __name__ == "__main__":
    main()
