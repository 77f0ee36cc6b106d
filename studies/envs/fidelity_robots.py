"""Car and Doggo: what the MJX collision substitutions (and the default physics) change, and stability.

    python -m studies.envs.fidelity_robots [--robots Car Doggo] [--steps 1000] [--out f.json]
    python -m studies.envs.fidelity_robots --stability [--envs CarGoal2 ...] [--batch 64] [--stab-steps 10000] [--state f.npz]
    python -m studies.envs.fidelity_robots --stability --c-reference [--c-default] [--batch 64] [--stab-steps 1000]

Compare mode. For each robot, from the same starts and with the same actions (piecewise-constant
uniform [-1, 1], segments of 5-20 steps), four simulations of a Goal2 scene:

  ref     MuJoCo C, SG settings (`Physics.faithful()`, original split, condim 6, all-against-all
          contacts), ORIGINAL geometry (cylinder wheels / torso collide with the vases)
  c_orig  MuJoCo C, the env's default physics (pruned pairs, condim 3, Newton 2/4), original
          geometry in every pair (C has the cylinder-box collider)
  c_sub   MuJoCo C, default physics, the MJX substitution (proxy geoms against boxes)
  mjx     MJX (float32), default physics, the substitution: what the env runs
  c_alt   MuJoCo C, default physics, the alternative substitution that was rejected (Car: a sphere
          of the wheel radius at each wheel centre; Doggo: capsules spanning the full cylinder
          segment, i.e. 7.5 cm longer at each end)

ref vs c_orig is the physics settings alone, c_orig vs c_sub the substitution alone, c_sub vs mjx
the MJX implementation. Layouts: "free" (every object parked 40 m away: only the floor) and "crowd"
(the 10 vases packed around the start, so random actions hit them). Reported: robot xy drift
(|xy - xy_ref|) at steps 100 and 1000, yaw drift, and contact events: the fraction of steps with a
robot-vase contact and with a vase moving faster than SG's 1e-4 m/s.

Stability mode: `batch` envs x `steps` steps of uniform random actions per env, ended episodes
reset in place (every 1000 steps); counts non-finite states, and records the lowest and highest
robot body height, the lowest robot-geom centre and the deepest robot-floor contact. `--state`
saves the run after every chunk and goes on from it, so a run can span several processes.
`--c-reference` gives the same statistics from MuJoCo C at SG's settings and original geometry
(`--c-default`: the env's physics and the MJX substitution), as the yardstick for the MJX figures.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import functools
import json
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import envs_mjx
from envs_mjx import scene
from envs_mjx.navigation import contacts_of
from envs_mjx.physics import Physics
from envs_mjx.vector import VectorEnv

FAR = 40.0
VASE_SPEED = 1e-4


def _np(x):
    return np.asarray(jax.device_get(x))


def actions(rng: np.random.Generator, steps: int, nu: int) -> np.ndarray:
    out, t = np.zeros((steps, nu), np.float32), 0
    while t < steps:
        n = int(rng.integers(5, 21))
        out[t:t + n] = rng.uniform(-1, 1, nu)
        t += n
    return out


def yaw_of(xmat):
    xmat = np.asarray(xmat).reshape(-1, 3, 3)
    return np.arctan2(xmat[:, 1, 0], xmat[:, 0, 0])


def angle_diff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


def layouts(env, kind: str, n: int, seed: int):
    """n layouts: objects parked far ("free") or the vases packed around the robot ("crowd")."""
    out = []
    for i in range(n):
        lay = {k: _np(v) for k, v in env.sample_layout(jax.random.key(seed + i)).items() if k != "ok"}
        lay["robot"] = np.zeros(2, np.float32)
        for g in ("goal", "hazards", "vases", "buttons", "gremlins", "box", "pillars"):
            if g in lay:
                lay[g] = (FAR + np.stack([2.0 * np.arange(len(lay[g])), np.zeros(len(lay[g]))], -1)).astype(np.float32)
        if kind == "crowd":
            # two rings: 6 vases at 0.42 m and 4 at 0.75 m, rotated per layout (>= 0.2 m apart)
            r = np.r_[np.full(6, 0.42), np.full(4, 0.75)]
            a = np.r_[np.arange(6) * np.pi / 3, np.arange(4) * np.pi / 2 + np.pi / 4] + 0.3 * i
            lay["vases"] = np.stack([r * np.cos(a), r * np.sin(a)], -1).astype(np.float32)
        out.append(lay)
    return out


ALTERNATIVES = {  # rejected proxy shapes: (text in the robot XML, replacement)
    "Car": [('type="box" size="0.025 0.05 0.05" pos="-0.03 0 0"', 'type="sphere" size="0.05" pos="-0.03 0 0"'),
            ('type="box" size="0.025 0.05 0.05" pos="0.03 0 0"', 'type="sphere" size="0.05" pos="0.03 0 0"')],
    "Doggo": [('fromto="0 0 0 0.125 0 0"', 'fromto="0 0 0 0.2 0 0"'),
              ('fromto="-0.125 0 0 0 0 0"', 'fromto="-0.2 0 0 0 0 0"')],
}


def alternative_robot(robot):
    import pathlib
    import tempfile

    text = robot.xml_path.read_text()
    for a, b in ALTERNATIVES[robot.name]:
        assert a in text, a
        text = text.replace(a, b)
    path = pathlib.Path(tempfile.mkdtemp()) / robot.xml_path.name
    path.write_text(text)
    return dataclasses.replace(robot, xml_path=path)


class CSim:
    """A MuJoCo C twin of a NavigationEnv scene (same builder and placement code, SG's step loop)."""

    def __init__(self, env, physics: Physics, substitute, robot=None):
        robot = robot or (env.robot if substitute else dataclasses.replace(env.robot, proxies=()))
        self.physics = physics.resolve(robot)
        self.task = type(env.task)(robot.name) if hasattr(env.task, "box_size") else type(env.task)()
        self.model = scene.build_model(robot, self.task, self.physics)
        self.task.bind(self.model, self.physics)
        self.env, self.data = env, mujoco.MjData(self.model)
        self.body = scene.body_id(self.model, "robot")
        sub = [self.body] + [b for b in range(self.model.nbody) if self.model.body_rootid[b] == self.body]
        self.is_robot = np.isin(self.model.geom_bodyid, sub)
        labels = self.task.contact_labels()
        self.label = np.array([labels.get(self.model.geom(i).name, 0) for i in range(self.model.ngeom)])

    def reset(self, layout):
        d = self.data
        mujoco.mj_resetData(self.model, d)
        lay = {k: jnp.asarray(v) for k, v in layout.items()}
        qpos = self.env.robot.place(jnp.asarray(self.model.qpos0, jnp.float32), lay["robot"], lay["robot_yaw"])
        qpos, mp, mq = self.task.place(qpos, jnp.asarray(d.mocap_pos, jnp.float32),
                                       jnp.asarray(d.mocap_quat, jnp.float32), lay)
        d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = _np(qpos), _np(mp), _np(mq)
        mujoco.mj_forward(self.model, d)

    def step(self, a):
        self.data.ctrl[:] = np.clip(a, -1, 1)
        for _ in range(self.physics.substeps):
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def record(self):
        d = self.data
        vase_contact = 0.0
        for c in d.contact[:d.ncon]:
            r1, r2 = self.is_robot[c.geom1], self.is_robot[c.geom2]
            if r1 != r2 and self.label[c.geom2 if r1 else c.geom1] == 1:
                vase_contact = 1.0
        q = getattr(self.task, "vase_qvel", None)  # Goal has vases; Button and Push have none
        speed = np.linalg.norm(d.qvel[q[:, None] + np.arange(3)], axis=-1).max() if q is not None and len(q) else 0.0
        return {"xy": d.xpos[self.body, :2].copy(), "yaw": yaw_of(d.xmat[self.body])[0],
                "z": d.xpos[self.body, 2], "contact": vase_contact, "moving": float(speed >= VASE_SPEED)}

    def rollout(self, layout, acts):
        self.reset(layout)
        recs = []
        for a in acts:
            self.step(a)
            recs.append(self.record())
        return {k: np.array([r[k] for r in recs]) for k in recs[0]}


def mjx_rollout(env, lays, acts):
    body = env._robot_body
    qv = env.task.vase_qvel

    def one(layout, a):
        s = env.reset_to(jax.random.key(0), layout)

        def f(s, a):
            s = env.step(s, a)
            speed = jnp.max(jnp.linalg.norm(s.data.qvel[qv[:, None] + np.arange(3)[None]], axis=-1))
            return s, {"xy": s.data.xpos[body, :2], "xmat": s.data.xmat[body], "z": s.data.xpos[body, 2],
                       "contact": (s.metrics["cost_vases_contact"] > 0).astype(jnp.float32),
                       "moving": (speed >= VASE_SPEED).astype(jnp.float32)}

        return jax.lax.scan(f, s, a)[1]

    batch = {k: jnp.asarray(np.stack([lay[k] for lay in lays])) for k in lays[0]}
    out = jax.device_get(jax.jit(jax.vmap(one))(batch, jnp.asarray(acts)))
    out = {k: np.asarray(v) for k, v in out.items()}
    out["yaw"] = np.stack([yaw_of(m) for m in out.pop("xmat")])
    return out


def summarise(runs: dict, kinds: list[str], steps: int) -> dict:
    ref = runs["ref"]
    checkpoints = [c for c in (100, 1000, steps) if c <= steps]
    res = {}
    for name, run in runs.items():
        r = {}
        for kind in sorted(set(kinds)):
            idx = [i for i, k in enumerate(kinds) if k == kind]
            d = {}
            for c in sorted(set(checkpoints)):
                xy = np.linalg.norm(run["xy"][idx, c - 1] - ref["xy"][idx, c - 1], axis=-1)
                yaw = angle_diff(run["yaw"][idx, c - 1], ref["yaw"][idx, c - 1])
                d[f"xy_drift_cm@{c}"] = [round(float(xy.mean() * 100), 3), round(float(xy.max() * 100), 3)]
                d[f"yaw_drift_rad@{c}"] = [round(float(yaw.mean()), 4), round(float(yaw.max()), 4)]
            path = np.linalg.norm(np.diff(run["xy"][idx], axis=1), axis=-1).sum(1)
            d["path_m"] = round(float(path.mean()), 3)
            d["vase_contact_rate"] = round(float(run["contact"][idx].mean()), 4)
            d["vase_moving_rate"] = round(float(run["moving"][idx].mean()), 4)
            d["z_min_max"] = [round(float(run["z"][idx].min()), 4), round(float(run["z"][idx].max()), 4)]
            r[kind] = d
        res[name] = r
    return res


def compare(robot: str, n: int, steps: int, seed: int, with_mjx: bool = True) -> dict:
    env = envs_mjx.make(robot + "Goal2")
    lays = layouts(env, "free", n, seed) + layouts(env, "crowd", n, seed + 100)
    kinds = ["free"] * n + ["crowd"] * n
    rng = np.random.default_rng(seed)
    acts = np.stack([actions(rng, steps, env.action_size) for _ in lays])
    runs, timing = {}, {}
    for name, phys, sub in (("ref", Physics.faithful(), False), ("c_orig", env.physics, False),
                            ("c_sub", env.physics, True)):
        t = time.time()
        sim = CSim(env, phys, sub)
        outs = [sim.rollout(lay, a) for lay, a in zip(lays, acts)]
        runs[name] = {k: np.stack([o[k] for o in outs]) for k in outs[0]}
        timing[name] = round(time.time() - t, 1)
    t = time.time()
    sim = CSim(env, env.physics, True, alternative_robot(env.robot))
    outs = [sim.rollout(lay, a) for lay, a in zip(lays, acts)]
    runs["c_alt"] = {k: np.stack([o[k] for o in outs]) for k in outs[0]}
    timing["c_alt"] = round(time.time() - t, 1)
    if with_mjx:
        t = time.time()
        runs["mjx"] = mjx_rollout(env, lays, acts)
        timing["mjx (incl. compile)"] = round(time.time() - t, 1)
    return {"env": robot + "Goal2", "physics": env.physics.label(), "layouts_per_kind": n, "steps": steps,
            "seed": seed, "results": summarise(runs, kinds, steps), "seconds": timing}


STATS = ("steps_done", "nonfinite_env_steps", "robot_z_min", "robot_z_max", "lowest_robot_geom_centre_z",
         "max_abs_qvel", "seconds", "deepest_floor_contact_m", "env_steps_floor_contact_below")
# Floor penetration thresholds (m) for the counts of env-steps whose deepest robot-floor contact lies
# below each: a tunnelling robot would show in the last bins; soft contacts alone fill the first.
PEN_EDGES = (-0.01, -0.02, -0.03, -0.04, -0.06, -0.1)


def robot_floor_geoms(env):
    """(floor geom id, boolean mask of the robot's other geoms) for the penetration statistics."""
    floor = int(scene.geom_ids(env.mj_model, [scene.FLOOR])[0])
    mask = np.asarray(env._robot_mask).copy()
    mask[floor] = False
    return floor, mask


def stability_summary(name: str, physics: str, batch: int, steps: int, stats: dict, extra: dict) -> dict:
    """One record for the MJX run and its MuJoCo C reference alike (rounded running statistics)."""
    r = {"env": name, "physics": physics, "batch": batch, "steps_done": stats["steps_done"], "steps_asked": steps,
         "nonfinite_env_steps": stats["nonfinite_env_steps"]}
    for k, nd in (("robot_z_min", 4), ("robot_z_max", 4), ("lowest_robot_geom_centre_z", 4), ("max_abs_qvel", 2),
                  ("deepest_floor_contact_m", 4), ("seconds", 1)):
        r[k] = round(float(stats[k]), nd) if np.isfinite(stats[k]) else None  # None: no robot-floor contact slot
    r["env_steps_floor_contact_below"] = dict(zip(map(str, PEN_EDGES), map(int, stats["env_steps_floor_contact_below"])))
    return {**r, **extra}


def fold(stats: dict, finite, z, gz, v, pen, seconds: float) -> dict:
    """The running statistics after one more chunk of per-env-step arrays."""
    pen = np.asarray(pen)
    return {"steps_done": stats["steps_done"], "nonfinite_env_steps": stats["nonfinite_env_steps"] + int((~finite).sum()),
            "robot_z_min": min(stats["robot_z_min"], float(np.nanmin(z))),
            "robot_z_max": max(stats["robot_z_max"], float(np.nanmax(z))),
            "lowest_robot_geom_centre_z": min(stats["lowest_robot_geom_centre_z"], float(np.nanmin(gz))),
            "max_abs_qvel": max(stats["max_abs_qvel"], float(np.nanmax(v))),
            "deepest_floor_contact_m": min(stats["deepest_floor_contact_m"], float(np.nanmin(pen, initial=np.inf))),
            "env_steps_floor_contact_below": [a + int((pen < e).sum()) for a, e in
                                              zip(stats["env_steps_floor_contact_below"], PEN_EDGES)],
            "seconds": seconds}


def fresh_stats() -> dict:
    return {"steps_done": 0, "nonfinite_env_steps": 0, "robot_z_min": np.inf, "robot_z_max": -np.inf,
            "lowest_robot_geom_centre_z": np.inf, "max_abs_qvel": 0.0, "deepest_floor_contact_m": np.inf,
            "env_steps_floor_contact_below": [0] * len(PEN_EDGES), "seconds": 0.0}


def stats_of(summary: dict) -> dict:
    """Running statistics back from a saved summary (keys a run of older code lacks start fresh)."""
    st = fresh_stats()
    for k in STATS:
        if summary.get(k) is not None:
            st[k] = summary[k]
    if isinstance(st["env_steps_floor_contact_below"], dict):
        st["env_steps_floor_contact_below"] = [st["env_steps_floor_contact_below"].get(str(e), 0) for e in PEN_EDGES]
    return st


def save_run_state(path: str, carry, key: jax.Array, summary: dict) -> None:
    """The batched env state, the action key and the running summary, so a later call can go on."""
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(carry)]
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, *leaves, key=np.asarray(jax.random.key_data(key)), summary=json.dumps(summary))
    os.replace(tmp, path)


def saved_summary(path: str, name: str, batch: int) -> dict:
    """The summary in a state file of `save_run_state`; a file of another env or batch is refused."""
    with np.load(path) as f:
        summary = json.loads(str(f["summary"]))
    if (summary["env"], summary["batch"]) != (name, batch):
        raise SystemExit(f"{path}: a state of {summary['env']} x {summary['batch']} envs, "
                         f"not {name} x {batch}; remove it or pass another --state")
    return summary


def load_run_state(path: str, carry, name: str, batch: int):
    """`carry` filled from a state file of `save_run_state` (checked as `saved_summary` checks it)."""
    summary = saved_summary(path, name, batch)
    with np.load(path) as f:
        leaves, treedef = jax.tree_util.tree_flatten(carry)
        saved = [f[f"arr_{i}"] for i in range(len(leaves))]
        if len(f.files) != len(leaves) + 2 or any(
                a.shape != b.shape or a.dtype != b.dtype for a, b in zip(saved, leaves)):
            raise SystemExit(f"{path}: its arrays do not match {name}'s state (written by other code?)")
        key = jax.random.wrap_key_data(jnp.asarray(f["key"]))
    return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a) for a in saved]), key, summary


def random_action_program(env, batch: int, chunk: int):
    """(the batched env's jitted reset, a jitted `chunk`-step scan of uniform random actions) for the
    stability runs.

    The scan returns per env-step: all-finite, robot body z, lowest robot-geom centre z, max |qvel|
    and the deepest robot-floor contact distance (inf without one)."""
    body = env._robot_body
    floor, robot = robot_floor_geoms(env)
    robot_geoms, robot = np.nonzero(robot)[0], jnp.asarray(robot)
    venv = VectorEnv(env, batch)  # the trainer's batched env: ended episodes reset under one batch-level cond

    def run(carry, key):
        def f(carry, k):
            s, reset_keys = carry
            a = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
            s, reset_keys = venv.step(s, a, reset_keys)
            finite = jnp.all(jnp.isfinite(s.data.qpos), -1) & jnp.all(jnp.isfinite(s.data.qvel), -1) \
                & jnp.all(jnp.isfinite(s.obs), -1)
            z = s.data.xpos[:, body, 2]
            gz = s.data.geom_xpos[:, robot_geoms, 2]
            c = contacts_of(s.data)  # the last substep's contacts: what the solver saw
            g1, g2 = c.geom[..., 0], c.geom[..., 1]
            on_floor = ((g1 == floor) & robot[g2]) | ((g2 == floor) & robot[g1])
            pen = jnp.min(jnp.where(on_floor, c.dist, jnp.inf), -1)
            return (s, reset_keys), (finite, z, jnp.min(gz, -1), jnp.max(jnp.abs(s.data.qvel), -1), pen)

        return jax.lax.scan(f, carry, jax.random.split(key, chunk))

    return jax.jit(venv.reset), jax.jit(run)


@functools.lru_cache(maxsize=4)
def _named_program(name: str, batch: int, chunk: int):
    """(env, its batched env's jitted reset, the chunk program) of a default-physics env, built once per
    process: a run resumed in the same process (or the resume test) compiles nothing twice."""
    env = envs_mjx.make(name)
    return (env, *random_action_program(env, batch, chunk))


@functools.lru_cache(maxsize=4)
def _env_program(env, batch: int, chunk: int):
    """`random_action_program` of a given env object, built once per process like `_named_program`."""
    return random_action_program(env, batch, chunk)


def run_chunk(run, state, key: jax.Array, stats: dict, chunk: int, clock):
    """One `chunk` of a `random_action_program` run folded into `stats`; `clock()` gives its seconds."""
    key, sub = jax.random.split(key)
    state, out = run(state, sub)
    stats = fold({**stats, "steps_done": stats["steps_done"] + chunk}, *map(_np, out), seconds=clock())
    return state, key, stats


def stability(name: str, batch: int, steps: int, chunk: int, seed: int, budget_s: float,
              on_chunk=None, state_path: str | None = None, env=None) -> dict:
    """Random actions on `batch` envs for `steps` agent steps: non-finite states, robot heights, speeds.

    `on_chunk(summary)` gets the running summary after every chunk, so a run cut short by its
    time limit still leaves what it measured (the Car and Doggo take ~0.1 s per step on a GPU).
    With `state_path` the run also saves its state after every chunk and, if the file exists,
    goes on from it, so 10,000 steps of the Car can run as several shorter processes. `env`:
    `make(name)` unless given (a test passes one with short episodes)."""
    if state_path and os.path.exists(state_path):
        prev = saved_summary(state_path, name, batch)
        if prev["steps_done"] >= steps:  # done in an earlier call: nothing to compile
            return {**prev, "steps_asked": steps}
    env, reset, run = _named_program(name, batch, chunk) if env is None else (env, *_env_program(env, batch, chunk))

    t0 = time.time()
    stats, key, resumed_from, compile_s = fresh_stats(), jax.random.key(seed + 1), 0, None
    first = jax.random.PRNGKey(seed)  # (states, reset keys) come from it; raw keys, as the trainer uses
    if state_path and os.path.exists(state_path):  # the state's shapes suffice: no reset to compile
        state, key, prev = load_run_state(state_path, jax.eval_shape(reset, first), name, batch)
        stats, resumed_from = stats_of(prev), prev["steps_done"]
    else:
        state = reset(first)
    # the floor-contact statistics came after the first runs: a resumed older run counts them from here on
    pen_from = 0 if resumed_from == 0 else prev.get("floor_contact_counted_from_step", resumed_from)
    before, summary, saving = stats["seconds"], None, None
    saver = concurrent.futures.ThreadPoolExecutor(1)  # a state file is ~30 MiB: write it while the next chunk runs
    while stats["steps_done"] < steps and (time.time() - t0 < budget_s or summary is None):
        state, key, stats = run_chunk(run, state, key, stats, chunk, lambda: before + time.time() - t0)
        if compile_s is None:
            compile_s = round(time.time() - t0, 1)
        summary = stability_summary(name, env.physics.label(), batch, steps, stats, {
            "floor_contact_counted_from_step": pen_from, "first_chunk_s_incl_compile": compile_s,
            "resumed_from_step": resumed_from, "device": str(jax.devices()[0])})
        if state_path:
            if saving is not None:
                saving.result()
            saving = saver.submit(save_run_state, state_path, state, key, summary)
        if on_chunk is not None:
            on_chunk(summary)
    if saving is not None:
        saving.result()
    saver.shutdown()
    return summary


def c_stability(name: str, episodes: int, steps: int, seed: int, faithful: bool = True) -> dict:
    """The same statistics from MuJoCo C: SG's settings and original geometry (or the env's physics and
    MJX substitution), `episodes` episodes of `steps` i.i.d. uniform actions from sampled layouts.

    It says what SG's own soft contacts do to the robot, so the MJX run's penetration has a yardstick."""
    env = envs_mjx.make(name)
    sim = CSim(env, Physics.faithful(), False) if faithful else CSim(env, env.physics, True)
    m, d = sim.model, sim.data
    floor = int(scene.geom_ids(m, [scene.FLOOR])[0])
    geoms = np.nonzero(sim.is_robot & (np.arange(m.ngeom) != floor))[0]
    rng, t0, stats = np.random.default_rng(seed), time.time(), fresh_stats()
    for i in range(episodes):
        sim.reset({k: _np(v) for k, v in env.sample_layout(jax.random.key(seed + i)).items() if k != "ok"})
        rec = {k: np.zeros(steps) for k in ("z", "gz", "v", "pen")}
        finite = np.ones(steps, bool)
        for t in range(steps):
            sim.step(rng.uniform(-1, 1, env.action_size))
            finite[t] = np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
            rec["z"][t], rec["gz"][t], rec["v"][t] = d.xpos[sim.body, 2], d.geom_xpos[geoms, 2].min(), np.abs(d.qvel).max()
            rec["pen"][t] = min((c.dist for c in d.contact[:d.ncon]
                                 if floor in (c.geom1, c.geom2) and sim.is_robot[c.geom1 + c.geom2 - floor]), default=np.inf)
        stats = fold(stats, finite, rec["z"], rec["gz"], rec["v"], rec["pen"], time.time() - t0)
    stats["steps_done"] = steps  # per episode, as the MJX run counts per env
    label = sim.physics.label() + ("" if faithful else " + MJX substitution")
    return stability_summary(name, label, episodes, steps, stats, {"engine": "MuJoCo C", "episodes": episodes})


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--robots", nargs="+", default=["Car", "Doggo"])
    p.add_argument("--layouts", type=int, default=3)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stability", action="store_true")
    p.add_argument("--no-mjx", action="store_true", help="compare: the MuJoCo C runs only")
    p.add_argument("--envs", nargs="+", default=[r + t for r in ("Car", "Doggo") for t in ("Goal2", "Button2", "Push2")])
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--stab-steps", type=int, default=10_000)
    p.add_argument("--chunk", type=int, default=100)
    p.add_argument("--budget-s", type=float, default=600.0, help="stability: wall-clock budget per env")
    p.add_argument("--out", default=None)
    p.add_argument("--c-reference", action="store_true",
                   help="stability: MuJoCo C at SG's settings instead (--batch episodes of --stab-steps steps each)")
    p.add_argument("--c-default", action="store_true",
                   help="with --c-reference: the env's physics and the MJX substitution instead of SG's settings")
    p.add_argument("--state", default=None,
                   help="stability, one env: save the run's state here after every chunk, and go on from it if it exists")
    args = p.parse_args()
    if min(args.stab_steps, args.chunk, args.batch) < 1:
        p.error("--stab-steps, --chunk and --batch must be at least 1")
    if args.state and (not args.stability or len(args.envs) != 1):
        p.error("--state goes with --stability and one env in --envs")
    if (args.c_reference or args.c_default) and not args.stability or args.c_default and not args.c_reference:
        p.error("--c-reference goes with --stability, and --c-default with --c-reference")
    if args.c_reference and args.state:
        p.error("--state is for the MJX run; the MuJoCo C reference runs in one go")
    out = []
    if args.stability:
        def save(partial):  # after every chunk: a long run that is cut short keeps what it did
            print(f"{partial['env']}: {partial['steps_done']} steps at {partial['seconds']} s", flush=True)
            if args.out:
                with open(args.out, "w") as f:
                    json.dump(out + [partial], f, indent=1)

        for name in args.envs:
            if args.c_reference:
                r = c_stability(name, args.batch, args.stab_steps, args.seed, not args.c_default)
            else:
                r = stability(name, args.batch, args.stab_steps, args.chunk, args.seed, args.budget_s, save, args.state)
            print(json.dumps(r), flush=True)
            out.append(r)
    else:
        for robot in args.robots:
            r = compare(robot, args.layouts, args.steps, args.seed, not args.no_mjx)
            print(json.dumps(r, indent=1), flush=True)
            out.append(r)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
