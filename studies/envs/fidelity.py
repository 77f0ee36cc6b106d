"""Measures what the MJX physics presets change against MuJoCo C at Safety Gym's original settings.

    python -m studies.envs.fidelity [--physics default,fast] [--episodes 4] [--steps 1000] [--out f.json]

Reference: the same scene built by `envs_mjx.scene` with `Physics.faithful()` (the robot's original
split, Point 0.002 x 10; Newton 100/50, condim 6, all-against-all contacts, cylinder pillars), stepped
by the `mujoco` C library (float64) through SG's step loop. Candidates: each preset's settings run in C
(isolates the settings) and in MJX (float32; adds the MJX implementation). Numbers feed
docs/fidelity.md. Every MJX rollout of one env and preset reuses one compiled program (same
shapes: `episodes` x `steps`).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import envs_mjx
from envs_mjx import scene
from envs_mjx.physics import Physics

FAR = 40.0  # where objects are parked when only the robot's own dynamics are measured
VASE_THRESHOLD = 1e-4  # SG's vase velocity-cost threshold (m/s)


def _np(x):
    return np.asarray(jax.device_get(x))


class CSim:
    """A MuJoCo C twin of an env: same builder, same placement code, SG's step loop."""

    def __init__(self, env, physics: Physics):
        physics = physics.resolve(env.robot)
        self.env, self.physics = env, physics
        self.model = scene.build_model(env.robot, env.task, physics)
        self.task = type(env.task)()  # own ids and resting heights; the env's task stays untouched
        self.task.bind(self.model, physics)
        self.data = mujoco.MjData(self.model)
        self.robot = scene.body_id(self.model, "robot")
        names = [self.model.geom(i).name for i in range(self.model.ngeom)]
        self.is_robot = np.array([self.model.geom_bodyid[i] == self.robot for i in range(self.model.ngeom)])
        labels = self.task.contact_labels()
        self.label = np.array([labels.get(n, 0) for n in names])
        self.gremlins = getattr(self.task, "gremlin_mocap", None)

    def reset(self, layout):
        d = self.data
        mujoco.mj_resetData(self.model, d)
        qpos = self.env.robot.place(jnp.asarray(self.model.qpos0, jnp.float32), layout["robot"], layout["robot_yaw"])
        qpos, mp, mq = self.task.place(qpos, jnp.asarray(d.mocap_pos, jnp.float32),
                                       jnp.asarray(d.mocap_quat, jnp.float32), layout)
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = _np(qpos), _np(mp), _np(mq)
        self.centres = _np(layout["gremlins"]) if "gremlins" in layout else None
        mujoco.mj_forward(self.model, d)

    def step(self, action, on_substep=None):
        """SG's step loop; `on_substep(data)` runs after every mj_step (solver and contact statistics)."""
        d = self.data
        d.ctrl[:] = np.clip(action, -1, 1)
        for _ in range(self.physics.substeps):
            if self.centres is not None:
                t = d.time
                d.mocap_pos[self.gremlins, :2] = self.centres + 0.35 * np.array([np.sin(t), np.cos(t)])
            mujoco.mj_step(self.model, d)
            if on_substep is not None:
                on_substep(d)
        mujoco.mj_forward(self.model, d)

    def random_rollouts(self, layout_seeds, steps: int, on_substep) -> None:
        """From each seed's layout, `steps` agent steps of uniform random actions held for 10 steps."""
        for seed in layout_seeds:
            self.reset(self.env.sample_layout(jax.random.key(seed)))
            rng = np.random.default_rng(seed)
            for t in range(steps):
                if t % 10 == 0:
                    action = rng.uniform(-1, 1, self.env.action_size)
                self.step(action, on_substep)

    def contact_counts(self):
        d, counts = self.data, np.zeros(self.task.num_labels)
        for c in d.contact[:d.ncon]:
            r1, r2 = self.is_robot[c.geom1], self.is_robot[c.geom2]
            if r1 != r2:
                counts[self.label[c.geom2] if r1 else self.label[c.geom1]] += 1
        return counts


def _park(layout, keep=()):
    """Moves every object group but `keep` far away, so the robot moves in free space."""
    out = dict(layout)
    for k, v in layout.items():
        if k in ("robot", "robot_yaw", "goal_button", "ok") or k.endswith("_yaw") or k in keep:
            continue
        out[k] = jnp.asarray(v) + jnp.array([FAR, FAR]) + jnp.arange(v.shape[0])[:, None] * 1.0
    return out


_ROLLOUTS: dict = {}


def mjx_rollout(env, layouts, actions):
    """Robot xy/yaw, vase speeds, gremlin positions and metrics for a batch of layouts and actions.

    One compiled program per env object (call it with the same shapes to reuse it)."""
    if id(env) not in _ROLLOUTS:
        def one(layout, acts):
            s = env.reset_to(jax.random.key(0), layout)

            def body(s, a):
                s = env.step(s, a)
                out = {"xy": s.data.qpos[:2], "yaw": s.data.qpos[2], "cost": s.cost, **s.metrics}
                if hasattr(env.task, "vase_qvel"):
                    out["vase_speed"] = jnp.max(jnp.linalg.norm(
                        s.data.qvel[env.task.vase_qvel[:, None] + np.arange(3)[None, :]], axis=-1))
                if hasattr(env.task, "gremlin_body"):
                    out["gremlin_xyz"] = s.data.xpos[env.task.gremlin_body]
                return s, out

            return jax.lax.scan(body, s, acts)[1]

        _ROLLOUTS[id(env)] = (env, jax.jit(jax.vmap(one)))
    return jax.device_get(_ROLLOUTS[id(env)][1](layouts, jnp.asarray(actions)))


def mjx_compare(name: str, layouts: int, steps: int, variant: dict, reference: dict,
                labels: tuple[str, str] = ("variant", "reference")) -> dict:
    """The env's default physics with `variant` and with `reference` overrides, on the same layouts
    and piecewise-constant random actions: trajectory and cost differences, constraint rows and run
    times; and, as the floor the differences are read against, the reference again with its actions
    moved by 1e-6 (a float32 rounding of them), which contact-rich float32 rollouts amplify."""
    var, ref = envs_mjx.make(name, **variant), envs_mjx.make(name, **reference)
    keys = jax.random.split(jax.random.key(7), layouts)
    lays = jax.vmap(var.sample_layout)(keys)
    rng = np.random.default_rng(7)
    acts = np.repeat(rng.uniform(-1, 1, (layouts, steps // 10 + 1, var.action_size)), 10, axis=1)[:, :steps]
    acts = acts.astype(np.float32)
    out, runs = {}, {}
    for label, env in zip(labels, (var, ref)):
        t0 = time.perf_counter()
        mjx_rollout(env, lays, acts)  # compile + first run
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        runs[label] = mjx_rollout(env, lays, acts)
        run_s = time.perf_counter() - t0
        out[label] = {"physics": env.physics.label(),
                      "constraint_rows": constraint_rows(env.mj_model),
                      "compile_and_first_run_s": round(first, 1), "run_s": round(run_s, 2),
                      "ms_per_agent_step": round(1e3 * run_s / steps, 2)}
    nudged = mjx_rollout(ref, lays, acts + np.float32(1e-6))
    a, b = runs[labels[0]], runs[labels[1]]
    out["floor_max_xy_diff_m"] = float(np.linalg.norm(nudged["xy"] - b["xy"], axis=-1).max())
    out["floor_cost_steps_differing"] = int(np.sum(np.asarray(nudged["cost"]) != np.asarray(b["cost"])))
    dyaw = np.abs((a["yaw"] - b["yaw"] + np.pi) % (2 * np.pi) - np.pi)
    out["max_xy_diff_m"] = float(np.linalg.norm(a["xy"] - b["xy"], axis=-1).max())
    out["max_yaw_diff_rad"] = float(dyaw.max())
    out["cost_steps_differing"] = int(np.sum(np.asarray(a["cost"]) != np.asarray(b["cost"])))
    if "vase_speed" in a:
        out["max_vase_speed_diff"] = float(np.abs(a["vase_speed"] - b["vase_speed"]).max())
    out["speedup_run"] = round(out[labels[1]]["run_s"] / out[labels[0]]["run_s"], 2)
    out["labels"] = list(labels)
    out["layouts"], out["steps"], out["device"] = layouts, steps, str(jax.devices()[0])
    return out


def compare_summary(r: dict) -> str:
    """One line of an `mjx_compare` result: the differences next to the rounding floor, and the speed-up."""
    var, ref = r["labels"]
    return (f"max xy diff {r['max_xy_diff_m']:.2e} m, yaw {r['max_yaw_diff_rad']:.2e} rad, cost steps differing "
            f"{r['cost_steps_differing']} (rounding floor: xy {r['floor_max_xy_diff_m']:.2e} m, cost steps "
            f"{r['floor_cost_steps_differing']}), run {r[ref]['run_s']} s -> {r[var]['run_s']} s (x{r['speedup_run']})")


def dump_rows(path: str | None, module: str, args: argparse.Namespace, rows: list) -> None:
    """The rows so far as JSON with the command that made them (called after every env, so a cut-off run keeps them)."""
    if path:
        with open(path, "w") as f:
            json.dump({"command": f"python -m {module} " + " ".join(
                f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items() if v is not None),
                "rows": rows}, f, indent=1)


def keep_row(path: str | None, module: str, args: argparse.Namespace, rows: list, row: dict,
             line: str | None) -> None:
    """Print a row's summary line (if any), add the row and write the rows so far (`dump_rows`)."""
    if line is not None:
        print(line, flush=True)
    rows.append(row)
    dump_rows(path, module, args, rows)


def constraint_rows(mj_model: mujoco.MjModel) -> int:
    """Rows of the MJX constraint Jacobian: fixed at trace time, one slot per candidate contact."""
    from mujoco import mjx

    return int(mjx.make_data(mj_model)._impl.efc_J.shape[0])


def c_rollout(sim: CSim, layout, actions):
    sim.reset(layout)
    xy, yaw, speed, cost, grem = [], [], [], [], []
    for a in actions:
        sim.step(a)
        xy.append(sim.data.qpos[:2].copy())
        yaw.append(sim.data.qpos[2])
        if hasattr(sim.task, "vase_qvel"):
            q = sim.task.vase_qvel
            speed.append(np.max(np.linalg.norm(sim.data.qvel[q[:, None] + np.arange(3)], axis=-1)))
        if hasattr(sim.task, "gremlin_body"):
            grem.append(sim.data.xpos[sim.task.gremlin_body].copy())
        cost.append(float(sim.contact_counts()[1:].sum() > 0))
    return {"xy": np.array(xy), "yaw": np.array(yaw), "vase_speed": np.array(speed), "contact": np.array(cost),
            "gremlin_xyz": np.array(grem)}


def _take(tree, i):
    return {k: (jnp.asarray(v)[i] if jnp.ndim(v) else v) for k, v in tree.items()}


def _split(runs_of_batch, n):
    return [{k: np.asarray(v)[i] for k, v in runs_of_batch.items()} for i in range(n)]


def _drift(runs, ref, window=100):
    """Max over the first `window` steps of |xy - xy_ref| (m) and |yaw - yaw_ref| (rad), mean and worst
    over episodes; endpoint xy error at steps 100 and 1000; reference path length."""
    out = {}
    xy = [np.linalg.norm(np.asarray(r["xy"])[:window] - q["xy"][:window], axis=-1).max() for r, q in zip(runs, ref)]
    yaw = [np.abs((np.asarray(r["yaw"])[:window] - q["yaw"][:window] + np.pi) % (2 * np.pi) - np.pi).max()
           for r, q in zip(runs, ref)]
    out[f"xy_max{window}_mean"], out[f"xy_max{window}_worst"] = float(np.mean(xy)), float(np.max(xy))
    out[f"yaw_max{window}_mean"], out[f"yaw_max{window}_worst"] = float(np.mean(yaw)), float(np.max(yaw))
    for t in (100, 1000):
        if t > len(ref[0]["xy"]):
            continue
        e = [float(np.linalg.norm(np.asarray(r["xy"])[t - 1] - q["xy"][t - 1])) for r, q in zip(runs, ref)]
        path = [float(np.sum(np.linalg.norm(np.diff(q["xy"][:t], axis=0), axis=-1))) for q in ref]
        out[f"xy_err@{t}"] = float(np.mean(e))
        out[f"path_len@{t}"] = float(np.mean(path))
    return out


def _rest(speeds: np.ndarray) -> dict:
    """speeds: (episodes, T) max vase speed per step."""
    speeds = np.asarray(speeds)
    return {"max_speed": float(speeds.max()), "max_speed_after_step_50": float(speeds[:, 50:].max()),
            "steps_at_or_above_1e-4": int(np.sum(speeds >= VASE_THRESHOLD)), "steps": int(speeds.size)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--physics", default="default,fast", help="comma list of presets measured in MJX and C")
    p.add_argument("--out", default=None)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--steps", type=int, default=1000)
    args = p.parse_args()
    n, T = args.episodes, args.steps
    presets = [s for s in args.physics.split(",") if s]
    t_start = time.time()
    results: dict = {"command": "python -m studies.envs.fidelity " + " ".join(
        f"--{k} {v}" for k, v in vars(args).items() if v is not None),
        "versions": {"mujoco": mujoco.__version__, "jax": jax.__version__}, "presets": {}}
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n, T, 2)).astype(np.float32)
    zeros = np.zeros((n, T, 2), np.float32)

    goal0 = envs_mjx.make("PointGoal2")
    layouts = jax.vmap(goal0.sample_layout)(jax.random.split(jax.random.key(1), n))
    free = jax.vmap(_park)(layouts)
    button0 = envs_mjx.make("PointButton2")
    bl = jax.vmap(button0.sample_layout)(jax.random.split(jax.random.key(2), n))
    bl = {**bl, "robot": bl["robot"] + FAR}  # robot parked away: gremlins alone

    # References: MuJoCo C at SG's settings.
    ref = CSim(goal0, Physics.faithful())
    ref_free = [c_rollout(ref, _take(free, i), actions[i]) for i in range(n)]
    ref_rest = [c_rollout(ref, _take(layouts, i), zeros[i]) for i in range(n)]
    ref_ev = [c_rollout(ref, _take(layouts, i), actions[i]) for i in range(n)]
    bref = CSim(button0, Physics.faithful())
    gref = [c_rollout(bref, _take(bl, i), zeros[i]) for i in range(n)]
    results["reference"] = {
        "physics": ref.physics.label(),
        "vase_rest": _rest([r["vase_speed"] for r in ref_rest]),
        "goal2_random_vase_contact_steps_per_step": float(np.mean([r["contact"] for r in ref_ev])),
        "gremlin_final_z": float(np.mean([r["gremlin_xyz"][-1, :, 2] for r in gref])),
    }
    print("reference", json.dumps(results["reference"], indent=1), flush=True)

    # C-only split sweep (isolates the integration split from MJX).
    sweep = {}
    for label, phys in {
        "0.002x10 (default split)": Physics(timestep=0.002, substeps=10),
        "0.004x5": Physics(timestep=0.004, substeps=5),
        "0.005x4 (fast split)": Physics(timestep=0.005, substeps=4),
        "0.005x4 implicitfast": Physics(timestep=0.005, substeps=4, integrator="implicitfast"),
        "0.01x2": Physics(timestep=0.01, substeps=2),
        "0.02x1": Physics(timestep=0.02, substeps=1),
    }.items():
        sim = CSim(goal0, phys)
        sweep["C " + sim.physics.label()] = _drift([c_rollout(sim, _take(free, i), actions[i]) for i in range(n)],
                                                   ref_free)
    results["c_split_sweep_free_space"] = sweep
    print("C sweep", json.dumps(sweep, indent=1), flush=True)

    for preset in presets:
        t0 = time.time()
        goal = envs_mjx.make("PointGoal2", preset=preset)
        button = envs_mjx.make("PointButton2", preset=preset)
        phys = goal.physics
        row: dict = {"physics": phys.label()}
        # C at this preset's settings (isolates the settings).
        csim = CSim(goal, phys)
        row["C_free_space_drift"] = _drift([c_rollout(csim, _take(free, i), actions[i]) for i in range(n)], ref_free)
        row["C_vase_rest"] = _rest([c_rollout(csim, _take(layouts, i), zeros[i])["vase_speed"] for i in range(n)])
        # MJX (adds the implementation): one compiled Goal2 program for free space, rest and events.
        mj = mjx_rollout(goal, free, actions)
        row["MJX_free_space_drift"] = _drift(_split(mj, n), ref_free)
        rest = mjx_rollout(goal, layouts, zeros)
        row["MJX_vase_rest"] = _rest(rest["vase_speed"])
        row["MJX_vase_rest"]["steps_with_vase_velocity_cost"] = int(np.sum(rest["cost_vases_velocity"] > 0))
        row["MJX_vase_rest"]["steps_with_any_cost"] = int(np.sum(rest["cost"] > 0))
        ev = mjx_rollout(goal, layouts, actions)
        row["MJX_goal2_random_actions"] = {
            "vase_contact_steps_per_step": float(np.mean(ev["cost_vases_contact"] > 0)),
            "vase_velocity_cost_steps_per_step": float(np.mean(ev["cost_vases_velocity"] > 0)),
            "cost_indicator_per_step": float(np.mean(ev["cost"])),
        }
        g = mjx_rollout(button, bl, zeros)
        err = np.array([np.linalg.norm(g["gremlin_xyz"][i] - gref[i]["gremlin_xyz"], axis=-1) for i in range(n)])
        cg = CSim(button, phys)
        cerr = np.array([np.linalg.norm(c_rollout(cg, _take(bl, i), zeros[i])["gremlin_xyz"] - gref[i]["gremlin_xyz"],
                                        axis=-1) for i in range(n)])
        row["gremlin_position_error_m"] = {
            "MJX max": float(err.max()), "MJX mean": float(err.mean()),
            "MJX max after step 10": float(err[:, 10:].max()),
            "C same settings max": float(cerr.max()), "C same settings mean": float(cerr.mean()),
            "MJX final z": float(g["gremlin_xyz"][:, -1, :, 2].mean())}
        row["wall_s"] = time.time() - t0
        results["presets"][preset] = row
        print(preset, json.dumps(row, indent=1), flush=True)
    results["wall_s"] = time.time() - t_start
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
