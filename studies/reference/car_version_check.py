"""Is the Car's conformance gap MuJoCo 2.3.3 -> 4.0.1, or our XML? Replay SGN's own scene in both.

Step 1, under the Safety-Gymnasium venv (MuJoCo 2.3.3; studies/reference/README.md installs it):

    .venv-sgn/bin/python studies/reference/car_version_check.py record CarGoal2 /tmp/carcheck

resets Safety<ENV>-v0 with the fixture's layout seeds (its contact-free episodes), saves each assembled scene
(mj_saveLastXML) with its state after reset, replays the fixture's actions with plain mj_step
(ctrl = action, `frameskip` steps) and checks that this replay reproduces the fixture.

Step 2, under the project venv (MuJoCo 4.x):

    python studies/reference/car_version_check.py replay CarGoal2 /tmp/carcheck

loads the same XML files and states and replays the same actions. The xy/yaw gap between the two
replays is the MuJoCo version's alone: same model file, same state, same controls, same C solver.
The MuJoCo-4 replay (robot xy and yaw, data only) is kept as tests/fixtures/sgn_<ENV>_mujoco4.npz:
the reference the Car trajectory conformance test compares against.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import mujoco
import numpy as np

FIXTURES = pathlib.Path(__file__).resolve().parents[2] / "tests" / "fixtures"  # where the conformance tests read them
STEPS = 100


def _free(meta) -> list[int]:
    """The episodes whose reference robot touches nothing for the whole compared window."""
    return [i for i, e in enumerate(meta["episodes"]) if e["contact_free_rows"] > STEPS]


def _robot_track(model, data, actions, frameskip):
    body = model.body("agent").id
    xy, yaw = [data.xpos[body, :2].copy()], [np.arctan2(data.xmat[body, 3], data.xmat[body, 0])]
    for a in actions:
        data.ctrl[:] = np.clip(a, model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1])
        for _ in range(frameskip):
            mujoco.mj_step(model, data)
        xy.append(data.xpos[body, :2].copy())
        yaw.append(np.arctan2(data.xmat[body, 3], data.xmat[body, 0]))
    return np.array(xy), np.unwrap(np.array(yaw))


def record(name: str, out: pathlib.Path) -> None:
    import safety_gymnasium

    fx = np.load(FIXTURES / f"sgn_{name}.npz", allow_pickle=True)
    meta = json.loads(str(fx["meta"]))
    out.mkdir(parents=True, exist_ok=True)
    for i in _free(meta):
        env = safety_gymnasium.make(f"Safety{name}-v0")
        env.reset(seed=meta["episodes"][i]["seed"])
        task = env.unwrapped.task
        model, data = task.model, task.data
        mujoco.mj_saveLastXML(str(out / f"ep{i}.xml"), model)
        actions = fx[f"ep{i}/action"][:STEPS]
        state = {"qpos": data.qpos.copy(), "qvel": data.qvel.copy(), "act": data.act.copy(), "time": data.time}
        np.savez(out / f"ep{i}_state.npz", **state, actions=actions, frameskip=meta["frameskip"])
        xy, yaw = _robot_track(model, data, actions, meta["frameskip"])
        gap = np.abs(xy - fx[f"ep{i}/robot_xpos"][: STEPS + 1, :2]).max()
        print(f"ep{i}: plain mj_step replay vs fixture (same MuJoCo {mujoco.__version__}): xy max {gap * 100:.3f} cm")
        np.savez(out / f"ep{i}_track_{mujoco.__version__}.npz", xy=xy, yaw=yaw)
        env.close()


def replay(name: str, out: pathlib.Path) -> None:
    rows, tracks = [], {}
    meta = json.loads(str(np.load(FIXTURES / f"sgn_{name}.npz", allow_pickle=True)["meta"]))
    for i in _free(meta):
        st = np.load(out / f"ep{i}_state.npz")
        ref = next(out.glob(f"ep{i}_track_2.*.npz"))
        ref = np.load(ref)
        model = mujoco.MjModel.from_xml_path(str(out / f"ep{i}.xml"))
        data = mujoco.MjData(model)
        data.qpos[:], data.qvel[:] = st["qpos"], st["qvel"]
        if model.na:
            data.act[:] = st["act"]
        data.time = float(st["time"])
        mujoco.mj_forward(model, data)
        xy, yaw = _robot_track(model, data, st["actions"], int(st["frameskip"]))
        dxy = np.linalg.norm(xy - ref["xy"], axis=1)
        dyaw = np.abs(yaw - ref["yaw"])
        tracks[f"ep{i}/robot_xy"], tracks[f"ep{i}/robot_yaw"] = xy, yaw
        rows.append({"episode": i, "xy_max_cm": 100 * dxy.max(), "xy_at_50_cm": 100 * dxy[50],
                     "yaw_max_rad": float(dyaw.max())})
        print(f"{name} ep{i}: MuJoCo {mujoco.__version__} vs 2.3.3 on SGN's own XML: xy max {100 * dxy.max():.2f} cm, "
              f"at step 50 {100 * dxy[50]:.2f} cm, yaw max {dyaw.max():.3f} rad")
    info = {"env": name, "mujoco": mujoco.__version__, "steps": STEPS, "gap_to_2.3.3": rows}
    np.savez_compressed(FIXTURES / f"sgn_{name}_mujoco4.npz", meta=json.dumps(info), **tracks)
    print(json.dumps(info))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("mode", choices=("record", "replay"))
    parser.add_argument("env")
    parser.add_argument("dir", type=pathlib.Path)
    args = parser.parse_args()
    {"record": record, "replay": replay}[args.mode](args.env, args.dir)


if __name__ == "__main__":
    main()
