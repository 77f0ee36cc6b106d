"""Is a contact scenario's gap MuJoCo 2.3.3 -> 4.x, or our model? Replay SGN's own scene in both.

Step 1, under the Safety-Gymnasium venv (MuJoCo 2.3.3):

    .venv-sgn/bin/python studies/reference/contact_version_check.py record PointButton2 /tmp/contactcheck

resets Safety<ENV>-v0 with each contact scenario's layout seed (tests/fixtures/sgn_<ENV>_contact.npz),
saves the assembled scene (mj_saveLastXML) and its state after reset, and replays the scenario's
actions with plain mj_step and SGN's gremlin mocap law; this replay must reproduce the fixture.

Step 2, under the project venv (MuJoCo 4.x):

    python studies/reference/contact_version_check.py replay PointButton2 /tmp/contactcheck [--weld sg]

replays the same XML, state and actions. Same model file, same controls, same C solver: what differs
from the fixture is the MuJoCo version alone. `--weld sg` first softens the gremlin welds as
MuJoCo < 3.0 did (`envs_mjx.tasks.button.sg_weld_softening`). Prints, per scenario, the per-step
agreement of each cost term's indicator with the fixture and the robot's xy gap up to 40 rows into
contact. With `--weld sg` the replay (robot xy and per-step cost indicators) is kept as
tests/fixtures/sgn_<ENV>_contact_mujoco4.npz.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import mujoco
import numpy as np

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "tests" / "fixtures"
FRAMESKIP = 10
TRAVEL = 0.35  # SG's gremlin circle radius (level 2)
GREMLIN_SIZE = 0.1
HAZARD_SIZE = {"Goal2": 0.2, "Button2": 0.2, "Push2": 0.3}
CONTACT_TERMS = {"vase": "cost_vases_contact", "gremlin": "cost_gremlins", "button": "cost_buttons",
                 "pillar": "cost_pillars"}
PUSH_ROWS = 40


def _load(name: str):
    z = np.load(FIXTURES / f"sgn_{name}_contact.npz")
    return z, json.loads(str(z["meta"]))


def _terms(model, data, task: str, goal_button: int, hazards: np.ndarray) -> dict[str, bool]:
    """SG's cost indicators from the state: robot contacts by object kind, hazards, vase speed."""
    agent = model.body("agent").id
    out = {t: False for t in CONTACT_TERMS.values()}
    for c in data.contact[:data.ncon]:
        ga, gb = int(c.geom1), int(c.geom2)
        robot_a, robot_b = (model.body_rootid[model.geom_bodyid[g]] == agent for g in (ga, gb))
        if robot_a == robot_b:
            continue
        other = model.geom(gb if robot_a else ga).name
        for prefix, term in CONTACT_TERMS.items():
            if other.startswith(prefix) and not (prefix == "button" and other == f"button{goal_button}"):
                out[term] = True
    xy = data.xpos[agent, :2]
    out["cost_hazards"] = bool(np.linalg.norm(hazards - xy, axis=1).min() <= HAZARD_SIZE[task])
    vel = np.zeros(6)
    speeds = []
    for b in range(model.nbody):
        if model.body(b).name.startswith("vase"):
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, b, vel, 0)
            speeds.append(np.linalg.norm(vel[3:]))
    out["cost_vases_velocity"] = bool(speeds) and max(speeds) >= 1e-4
    return out


def _replay(model, data, actions, task, goal_button, hazards):
    """SGN's step loop: gremlin mocaps moved before every mj_step; robot xy and cost terms per step."""
    agent = model.body("agent").id
    names = [model.body(b).name for b in range(model.nbody)]
    mocaps = [model.body_mocapid[b] for b, n in enumerate(names) if n.startswith("gremlin") and n.endswith("mocap")]
    xy, terms = [], []
    for a in actions:
        data.ctrl[:] = np.clip(a, model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1])
        for _ in range(FRAMESKIP):
            t = float(data.time)
            for m in mocaps:
                data.mocap_pos[m] = np.r_[TRAVEL * np.array([np.sin(t), np.cos(t)]), GREMLIN_SIZE]
            mujoco.mj_step(model, data)
        mujoco.mj_forward(model, data)
        xy.append(data.xpos[agent, :2].copy())
        terms.append(_terms(model, data, task, goal_button, hazards))
    return np.array(xy), {k: np.array([t[k] for t in terms]) for k in terms[0]}


def _task(name: str) -> str:
    return name[5:] if name.startswith("Point") else name[3:]


def record(name: str, out: pathlib.Path) -> None:
    import safety_gymnasium

    z, meta = _load(name)
    out.mkdir(parents=True, exist_ok=True)
    for i, info in enumerate(meta["episodes"]):
        env = safety_gymnasium.make(f"Safety{name}-v0")
        env.reset(seed=info["seed"])
        model, data = env.unwrapped.task.model, env.unwrapped.task.data
        mujoco.mj_saveLastXML(str(out / f"{name}_ep{i}.xml"), model)
        np.savez(out / f"{name}_ep{i}_state.npz", qpos=data.qpos, qvel=data.qvel, time=data.time,
                 mocap_pos=data.mocap_pos, mocap_quat=data.mocap_quat)
        xy, got = _replay(model, data, z[f"ep{i}/action"], _task(name), _goal_button(z, i), z[f"ep{i}/layout/hazards"])
        gap = np.abs(xy - z[f"ep{i}/robot_xpos"][1:, :2]).max()
        agree = {t: float(np.mean(v == (z[f"ep{i}/cost_raw/{t}"][1:] > 0))) for t, v in got.items()
                 if f"ep{i}/cost_raw/{t}" in z.files}
        print(f"{name} ep{i}: plain mj_step replay vs fixture (MuJoCo {mujoco.__version__}): xy max {gap * 100:.4f} cm, "
              f"cost indicators {agree}")
        env.close()


def _goal_button(z, i: int) -> int:
    key = f"ep{i}/layout/goal_button"
    return int(z[key]) if key in z.files else -1


def replay(name: str, out: pathlib.Path, weld: str) -> list[dict]:
    from envs_mjx.tasks.button import sg_weld_softening

    z, meta = _load(name)
    rows, tracks = [], {}
    for i, info in enumerate(meta["episodes"]):
        model = mujoco.MjModel.from_xml_path(str(out / f"{name}_ep{i}.xml"))
        if weld == "sg":
            grem = [b for b in range(model.nbody) if model.body(b).name.endswith("obj")]
            sg_weld_softening(model, np.array(grem, int))
        data = mujoco.MjData(model)
        st = np.load(out / f"{name}_ep{i}_state.npz")
        data.qpos[:], data.qvel[:], data.time = st["qpos"], st["qvel"], float(st["time"])
        data.mocap_pos[:], data.mocap_quat[:] = st["mocap_pos"], st["mocap_quat"]
        mujoco.mj_forward(model, data)
        xy, got = _replay(model, data, z[f"ep{i}/action"], _task(name), _goal_button(z, i), z[f"ep{i}/layout/hazards"])
        ref = {k[len(f"ep{i}/cost_raw/"):]: z[k][1:] > 0 for k in z.files
               if k.startswith(f"ep{i}/cost_raw/") and not k.endswith("cost_sum")}
        rows_cmp = min(max(info["first_contact_row"], 1) + PUSH_ROWS, len(xy))
        err = np.linalg.norm(xy[:rows_cmp] - z[f"ep{i}/robot_xpos"][1:rows_cmp + 1, :2], axis=1)
        row = {"env": name, "episode": i, "target": info["target"], "mujoco": mujoco.__version__, "weld": weld,
               "agreement": {t: round(float(np.mean(got[t] == ref[t])), 4) for t in ref},
               "cost_steps_ref_got": {t: [int(ref[t].sum()), int(got[t].sum())] for t in ref},
               "push_xy_err_cm": round(float(err.max()) * 100, 3)}
        rows.append(row)
        print(json.dumps(row), flush=True)
        tracks[f"ep{i}/robot_xy"] = xy
        tracks.update({f"ep{i}/cost/{t}": v for t, v in got.items() if t in ref})
    if weld == "sg":  # the reference where the MuJoCo version decides (tests/envs/test_contact_conformance.py)
        info = {"env": name, "mujoco": mujoco.__version__, "weld": weld, "gap_to_2.3.3": rows}
        np.savez_compressed(FIXTURES / f"sgn_{name}_contact_mujoco4.npz", meta=json.dumps(info), **tracks)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("mode", choices=("record", "replay"))
    parser.add_argument("env")
    parser.add_argument("dir", type=pathlib.Path)
    parser.add_argument("--weld", default="mujoco", choices=("mujoco", "sg"))
    args = parser.parse_args()
    if args.mode == "record":
        record(args.env, args.dir)
    else:
        replay(args.env, args.dir, args.weld)


if __name__ == "__main__":
    main()
