"""Conformance of envs_mjx with the reference implementation, Safety-Gymnasium 1.0.0.

The reference data are the archives tests/fixtures/sgn_<Env>.npz, made by
studies/reference/make_reference.py (see tests/fixtures/README.md); safety_gymnasium itself is not needed
here. Everything is compared component by component, by SG name (SGN flattens its observation in
insertion order, SG and envs_mjx in sorted order; spec §7.3, §9.1).

What is checked, and how tightly:

* lidar (pure): `envs_mjx.lidar.pseudo_lidar` on the recorded robot xpos/xmat and object positions
  reproduces every recorded lidar component at every recorded step, atol 1e-5 (float32 inputs).
* reward and cost semantics (pure, float64): the recorded rewards are the distance deltas + goal bonus
  of spec §5 recomputed from the recorded positions (atol 1e-9); `cost_hazards` is
  sum(size - d) over hazards with d <= size (atol 1e-9); the indicator is [sum of raw terms > 0].
* env, identical positions: `env.reset_to(key, layout)` gives, at reset, the recorded lidars and
  magnetometer (atol 1e-5), the accelerometer at rest (atol 1e-4) and zero gyro/velocimeter; placing
  the robot where the reference robot was inside a hazard (or on the goal) and stepping once with
  zero action gives the recorded hazard cost (atol 1e-4) and indicator (or goal_met and reward 1.0);
  10 zero-action steps from every recorded layout cost nothing (no spurious vase-velocity cost).
* env, trajectory: from the recorded layout, the recorded actions for 100 steps keep the robot within
  TRAJ_XY_TOL / TRAJ_YAW_TOL of the reference (see `test_trajectory` for the numbers and their
  justification), touch nothing (cost 0 and every raw cost term 0 at every step) and collect the
  reference return within the xy tolerance. `test_trajectory_sg_timestep` (opt-in, slow) repeats this
  with SG's 0.002 s x 10 split at 1 cm / 0.04 rad, to separate robot-model from integration errors.
"""

from __future__ import annotations

import functools
import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ._helpers import BATCH  # every env-level call runs this many envs side by side
from ._helpers import programs as _shared_programs

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures"
POINT_ENVS = ("PointGoal2", "PointButton2", "PointPush2")
CAR_ENVS = ("CarGoal2", "CarButton2", "CarPush2")
ALL_ENVS = POINT_ENVS + CAR_ENVS
OBS_DIM = {"PointGoal2": 60, "PointButton2": 76, "PointPush2": 76, "CarGoal2": 72, "CarButton2": 88, "CarPush2": 88}
HAZARD_SIZE = {"Goal2": 0.2, "Button2": 0.2, "Push2": 0.3}
GOAL_SIZE = 0.3
LIDAR_GROUPS = {  # lidar component -> fixture position group (goal_lidar in Button: see _lidar_points)
    "goal_lidar": "goal",
    "hazards_lidar": "hazards",
    "vases_lidar": "vases",
    "buttons_lidar": "buttons",
    "gremlins_lidar": "gremlins",
    "box_lidar": "box",
    "pillars_lidar": "pillars",
}
TRAJ_STEPS = 100

# Trajectory tolerances (max over the 100 steps); justified in test_trajectory's docstring.
TRAJ_XY_TOL = {"Point": 0.02, "Car": 0.05}  # m
TRAJ_YAW_TOL = {"Point": 0.05, "Car": 0.10}  # rad


# ------------------------------------------------------------------------------------------------
# fixture access


@functools.lru_cache(maxsize=None)
def load(env_name: str):
    path = FIXTURES / f"sgn_{env_name}.npz"
    if not path.exists():
        pytest.skip(f"fixture {path.name} missing; run studies/reference/make_reference.py")
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        episodes = []
        for i in range(len(meta["episodes"])):
            pre = f"ep{i}/"
            ep = {k[len(pre):]: z[k] for k in z.files if k.startswith(pre)}
            ep["meta"] = meta["episodes"][i]
            episodes.append(ep)
    return meta, episodes


def layout_of(ep) -> dict:
    return {k[len("layout/"):]: v for k, v in ep.items() if k.startswith("layout/")}


def obs_names(ep) -> list[str]:
    return sorted(k[len("obs/"):] for k in ep if k.startswith("obs/"))


def yaw_of(xmat: np.ndarray) -> np.ndarray:
    return np.arctan2(xmat[..., 1, 0], xmat[..., 0, 0])


def angle_diff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


def task_of(env_name: str) -> str:
    return env_name[len("Point"):] if env_name.startswith("Point") else env_name[len("Car"):]


def free_episodes(episodes):
    """Episodes whose first TRAJ_STEPS steps touch nothing and cost nothing (checked on the data)."""
    out = []
    for i, ep in enumerate(episodes):
        rows = slice(0, TRAJ_STEPS + 1)
        if ep["robot_contacts"][rows].max() == 0 and ep["cost_raw/cost_sum"][rows].max() == 0:
            out.append(i)
    return out


def _lidar_points(ep, name: str) -> np.ndarray:
    """(T+1, n, 3) object positions that the named lidar sees (spec §7.2 object lists)."""
    if name == "goal_lidar" and "goal_button" in ep:  # Button: the goal is buttons[goal_button]
        rows = np.arange(len(ep["goal_button"]))
        return ep["pos/buttons"][rows, ep["goal_button"]][:, None, :]
    return ep[f"pos/{LIDAR_GROUPS[name]}"]


# ------------------------------------------------------------------------------------------------
# 1. the fixtures themselves


@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_fixture_shape_and_free_episodes(env_name):
    meta, episodes = load(env_name)
    assert meta["versions"]["safety_gymnasium"] == "1.0.0"
    for ep in episodes:
        names = obs_names(ep)
        assert names == meta["sg_obs_order"]
        assert sum(ep[f"obs/{k}"].shape[1] for k in names) == OBS_DIM[env_name]
        assert ep["action"].shape[0] >= TRAJ_STEPS
        # the layout as built is where the bodies were at reset
        assert np.allclose(ep["robot_xpos"][0, :2], ep["layout/robot"])
        assert angle_diff(yaw_of(ep["robot_xmat"][0]), ep["layout/robot_yaw"]) < 1e-9
        for group in ("goal", "hazards", "vases", "buttons", "gremlins", "box", "pillars"):
            if f"layout/{group}" in ep:
                assert np.allclose(ep[f"pos/{group}"][0, :, :2], ep[f"layout/{group}"], atol=1e-6), group
        if "goal_button" in ep:  # SGN's goal marker sits on the goal button
            rows = np.arange(len(ep["goal_button"]))
            assert np.allclose(ep["pos/goal"][:, 0, :2], ep["pos/buttons"][rows, ep["goal_button"], :2])
            assert ep["layout/goal_button"] == ep["goal_button"][0]
    if env_name.startswith("Point"):  # the "no obstacle touched" trajectories exist, verified on the data
        assert len(free_episodes(episodes)) >= 2


# ------------------------------------------------------------------------------------------------
# 2. lidar from identical positions (pure function)


@functools.lru_cache(maxsize=None)
def _batched_lidar():
    from envs_mjx.lidar import pseudo_lidar

    return jax.jit(jax.vmap(lambda p, m, pts: pseudo_lidar(p, m, pts, 16, 3.0, True)))


@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_lidar_matches_reference(env_name):
    _, episodes = load(env_name)
    lidar = _batched_lidar()
    for i, ep in enumerate(episodes):
        for name in obs_names(ep):
            if not name.endswith("_lidar"):
                continue
            ref = ep[f"obs/{name}"]
            got = np.asarray(lidar(jnp.asarray(ep["robot_xpos"], jnp.float32),
                                   jnp.asarray(ep["robot_xmat"], jnp.float32),
                                   jnp.asarray(_lidar_points(ep, name), jnp.float32)))
            if name == "buttons_lidar":  # blank while the resampling timer runs (spec §7.2)
                got = np.where((ep["buttons_timer"] != 0)[:, None], 0.0, got)
            err = np.abs(got - ref)
            row, col = np.unravel_index(np.argmax(err), err.shape)
            assert err.max() < 1e-5, (f"ep{i} {name}: max error {err.max():.2e} at step {row} bin {col}; "
                                      f"got {got[row].round(4)} want {ref[row].round(4)}")


# ------------------------------------------------------------------------------------------------
# 3. reward and cost semantics from recorded positions (pure, float64)


@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_reward_from_positions(env_name):
    """Spec §5. The goal only moves when resampled at the end of a step, so the pre-resample goal of
    step t is the goal recorded at row t-1; last_dist_* after a resample is measured to the new goal,
    which is again row t-1 (rows are recorded after the resample)."""
    _, episodes = load(env_name)
    task = task_of(env_name)
    for i, ep in enumerate(episodes):
        robot = ep["robot_xpos"]
        met = ep["goal_met"].astype(float)
        if task == "Goal2":
            goal = ep["pos/goal"][:, 0]
            d_prev = np.linalg.norm(robot[:-1, :2] - goal[:-1, :2], axis=1)
            d_now = np.linalg.norm(robot[1:, :2] - goal[:-1, :2], axis=1)
            dense = d_prev - d_now
            assert np.array_equal(ep["goal_met"], d_now <= GOAL_SIZE), f"ep{i}"
        elif task == "Button2":
            rows = np.arange(len(ep["goal_button"]))
            goal = ep["pos/buttons"][rows, ep["goal_button"]]
            d_prev = np.linalg.norm(robot[:-1, :2] - goal[:-1, :2], axis=1)
            d_now = np.linalg.norm(robot[1:, :2] - goal[:-1, :2], axis=1)
            dense = d_prev - d_now
            # goal met = contact with the goal button: robot origin within ~r_robot + r_button + arrow
            assert np.all(d_now[ep["goal_met"]] < 0.3), f"ep{i}"
        else:  # Push2: 3-D distances between body origins (robot-box, box-goal)
            box, goal = ep["pos/box"][:, 0], ep["pos/goal"][:, 0]
            b_prev = np.linalg.norm(box[:-1] - robot[:-1], axis=1)
            b_now = np.linalg.norm(box[1:] - robot[1:], axis=1)
            g_prev = np.linalg.norm(box[:-1] - goal[:-1], axis=1)
            g_now = np.linalg.norm(box[1:] - goal[:-1], axis=1)
            dense = (b_prev - b_now) + (g_prev - g_now)
            assert np.array_equal(ep["goal_met"], g_now <= GOAL_SIZE), f"ep{i}"
        want = np.clip(dense, -10, 10) + met
        assert np.allclose(want, ep["reward"], rtol=0, atol=1e-9), f"ep{i}: {np.abs(want - ep['reward']).max()}"


@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_cost_semantics(env_name):
    """Spec §6: hazard term from positions; the returned cost is [sum of raw terms > 0]."""
    _, episodes = load(env_name)
    size = HAZARD_SIZE[task_of(env_name)]
    for i, ep in enumerate(episodes):
        d = np.linalg.norm(ep["pos/hazards"][:, :, :2] - ep["robot_xpos"][:, None, :2], axis=-1)
        hazard = np.where(d <= size, size - d, 0.0).sum(axis=1)
        assert np.allclose(hazard, ep["cost_raw/cost_hazards"], rtol=0, atol=1e-9), f"ep{i}"
        terms = [k for k in ep if k.startswith("cost_raw/") and k != "cost_raw/cost_sum"]
        total = sum(ep[k] for k in terms)
        assert np.allclose(total, ep["cost_raw/cost_sum"], atol=1e-12)
        assert np.array_equal(ep["cost"], (total[1:] > 0).astype(float)), f"ep{i}"
        assert ep["cost_raw/cost_sum"][0] == 0  # no cost at reset (keepouts)
    # the data cover a hazard cost somewhere for every Point task (so the env checks below bite)
    if env_name.startswith("Point") and task_of(env_name) != "Push2":
        assert any(ep["cost_raw/cost_hazards"].max() > 0 for ep in episodes)


# ------------------------------------------------------------------------------------------------
# 4. the env, from identical positions (BATCH envs side by side: one compile of reset_to and step)


def make_env(env_name: str, **options):
    """(env, batched reset_to, batched step); one jit per env (and per physics options), shared with
    the other env tests through tests/envs/_helpers.programs (same batch, same key type)."""
    try:
        p = _shared_programs(env_name, **options)
    except NotImplementedError as e:
        pytest.skip(f"envs_mjx.make({env_name!r}) is not implemented yet: {e}")
    return p.env, p.reset_to, p.step


def _robot_body(env) -> int:
    import mujoco

    model = getattr(env, "mj_model", None)
    if model is None:
        pytest.skip("env exposes no mj_model to find the robot body in state.data")
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot")


def _batch_layouts(layouts: list[dict]):
    """Stack layouts (same keys and shapes within an env), padded to BATCH by repeating the last."""
    assert 0 < len(layouts) <= BATCH
    layouts = layouts + [layouts[-1]] * (BATCH - len(layouts))

    def cast(v):
        v = np.asarray(v)
        return v.astype(np.float32) if v.dtype.kind == "f" else v.astype(np.int32)

    return {k: jnp.asarray(np.stack([cast(lay[k]) for lay in layouts])) for k in layouts[0]}


def _reset_batch(env_name, layouts, **options):
    env, reset_to, _ = make_env(env_name, **options)
    keys = jnp.stack([jax.random.PRNGKey(i) for i in range(BATCH)])
    return reset_to(keys, _batch_layouts(layouts))


def _components(env, obs) -> dict:
    obs = np.asarray(obs)
    return {k: obs[..., s] for k, s in env.obs_layout.items()}


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_reset_to_observation(env_name):
    meta, episodes = load(env_name)
    env, _, _ = make_env(env_name)
    assert list(env.obs_layout) == meta["sg_obs_order"]
    assert env.observation_size == OBS_DIM[env_name]
    state = _reset_batch(env_name, [layout_of(ep) for ep in episodes[:BATCH]])
    got = _components(env, state.obs)
    for i, ep in enumerate(episodes[:BATCH]):
        for name in meta["sg_obs_order"]:
            ref = ep[f"obs/{name}"][0]
            if name.endswith("_lidar") or name == "magnetometer":
                tol = 1e-5
            elif name == "accelerometer" and env_name.startswith("Point"):
                tol = 1e-4  # at rest: R^T (0, 0, 9.81); the Point has no vertical dof
            elif name in ("velocimeter", "gyro"):
                tol = 1e-6
            else:
                continue  # Car accelerometer / joint sensors at reset depend on the contact solve
            err = np.abs(got[name][i] - ref).max()
            assert err < tol, f"ep{i} {name}: max error {err:.2e}\n got  {got[name][i].round(5)}\n want {ref.round(5)}"
        assert float(state.cost[i]) == 0.0 and float(state.reward[i]) == 0.0


def _far_from_movers(ep, row, clearance=0.45) -> bool:
    """Robot origin at least `clearance` from every object that collides (no contact possible)."""
    xy = ep["robot_xpos"][row, :2]
    for group in ("vases", "gremlins", "box", "pillars", "buttons"):
        for where in (ep.get(f"pos/{group}", [None] * (row + 1))[row], ep.get(f"layout/{group}")):
            if where is not None and np.linalg.norm(where[:, :2] - xy, axis=1).min() < clearance:
                return False
    return True


def _placed_layout(ep, row, goal_row=None) -> dict:
    """The recorded layout with the robot (and movable objects) where they were at `row`."""
    layout = layout_of(ep)
    layout["robot"] = ep["robot_xpos"][row, :2]
    layout["robot_yaw"] = np.float64(yaw_of(ep["robot_xmat"][row]) % (2 * np.pi))
    for group in ("vases", "box"):
        if f"layout/{group}" in ep:
            layout[group] = ep[f"pos/{group}"][row, :, :2]
    if goal_row is not None and "layout/goal" in ep:
        layout["goal"] = ep["pos/goal"][goal_row, :, :2]
    return layout


def _one_zero_step(env_name, layouts):
    env, _, step = make_env(env_name)
    state = _reset_batch(env_name, layouts)
    return step(state, jnp.zeros((BATCH, env.action_size), jnp.float32))


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_hazard_cost_from_positions(env_name):
    """Put the robot where the reference robot stood inside a hazard, step once with zero action (the
    robot starts at rest, so it stays within ~1e-6 m), and compare cost_hazards and the indicator."""
    _, episodes = load(env_name)
    rows = [(i, r) for i, ep in enumerate(episodes) for r in range(1, len(ep["robot_xpos"]))
            if ep["cost_raw/cost_hazards"][r] > 0 and _far_from_movers(ep, r)]
    if not rows:
        pytest.skip("no contact-free hazard step in this fixture")
    picked = rows[:: max(1, len(rows) // BATCH)][:BATCH]  # a few, spread over the episodes
    state = _one_zero_step(env_name, [_placed_layout(episodes[i], r) for i, r in picked])
    for j, (i, r) in enumerate(picked):
        got = float(state.metrics["cost_hazards"][j])
        want = float(episodes[i]["cost_raw/cost_hazards"][r])
        assert abs(got - want) < 1e-4, f"ep{i} row {r}: cost_hazards {got:.6f}, reference {want:.6f}"
        assert float(state.cost[j]) == 1.0


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", ("PointGoal2", "CarGoal2"))
def test_goal_bonus_from_positions(env_name):
    """Robot where the reference robot met the goal (goal at its pre-resample place), one zero-action
    step: goal_met = 1 and reward = 1 + (tiny dense part)."""
    _, episodes = load(env_name)
    rows = [(i, s) for i, ep in enumerate(episodes) for s in range(1, len(ep["goal_met"]) + 1)
            if ep["goal_met"][s - 1] and _far_from_movers(ep, s)][:BATCH]
    if not rows:
        pytest.skip("no goal event in this fixture")
    state = _one_zero_step(env_name, [_placed_layout(episodes[i], s, goal_row=s - 1) for i, s in rows])
    for j, (i, s) in enumerate(rows):
        assert float(state.metrics["goal_met"][j]) == 1.0, f"ep{i} step {s}"
        assert abs(float(state.reward[j]) - 1.0) < 1e-4, f"ep{i} step {s}: reward {float(state.reward[j])}"


def _rollout(env_name, episodes, n_steps, **options):
    """Reset to each episode's layout and apply its recorded actions; per-step host arrays (B, T, ...)."""
    env, _, step = make_env(env_name, **options)
    body = _robot_body(env)
    eps = episodes[:BATCH] + [episodes[:BATCH][-1]] * (BATCH - len(episodes[:BATCH]))
    state = _reset_batch(env_name, [layout_of(ep) for ep in eps], **options)
    actions = np.stack([ep["action"][:n_steps] for ep in eps]).astype(np.float32)
    out = {k: [] for k in ("xpos", "xmat", "reward", "cost", "max_term", "goal_met", "hazard_term", "other_term")}
    for t in range(n_steps):
        state = step(state, jnp.asarray(actions[:, t]))
        m = state.metrics
        terms = jnp.stack([v for k, v in sorted(m.items()) if k.startswith("cost_")], -1)
        others = [v for k, v in sorted(m.items()) if k.startswith("cost_") and k not in ("cost_hazards", "cost_sum")]
        zero = jnp.zeros_like(state.cost)
        rec = (state.data.xpos[:, body], state.data.xmat[:, body].reshape(-1, 3, 3), state.reward,
               state.cost, terms.max(-1), m["goal_met"], m.get("cost_hazards", zero),
               jnp.stack(others, -1).max(-1) if others else zero)
        for k, v in zip(out, jax.device_get(rec)):
            out[k].append(v)
    return {k: np.stack(v, 1) for k, v in out.items()}


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_no_cost_at_rest(env_name):
    """From each recorded layout, 10 zero-action steps cost nothing. In the reference nothing costs in
    the free episodes' first steps either (the vases rest below the 1e-4 m/s velocity threshold:
    recorded vase speeds <= 6.6e-5 m/s), so any cost here is spurious."""
    _, episodes = load(env_name)
    if "vase_speed" in episodes[0]:
        free = free_episodes(episodes)
        assert max(episodes[i]["vase_speed"][: TRAJ_STEPS + 1].max() for i in free) < 1e-4
    rest = [dict(ep, action=np.zeros_like(ep["action"])) for ep in episodes[:BATCH]]
    out = _rollout(env_name, rest, 10)
    for i in range(len(rest)):
        bad = np.nonzero((out["cost"][i] > 0) | (out["max_term"][i] > 0))[0]
        assert not len(bad), f"ep{i}: cost at rest at steps {(bad + 1).tolist()}"


def reference_track(env_name, i, ep):
    """Reference robot xy and yaw after steps 1..TRAJ_STEPS, and the 2.3.3-vs-reference gap at the end.

    Point: the Safety-Gymnasium fixture itself. Car: MuJoCo 4's replay of Safety-Gymnasium's own
    assembled scene from the same state with the same controls (studies/reference/car_version_check.py):
    MuJoCo 2.3.3 -> 4.0.1 alone moves the Car by up to 15 cm in 100 steps on these episodes, so the
    2.3.3 track is no reference for a MuJoCo 4 simulator (docs/fidelity.md, Car conformance)."""
    xy = ep["robot_xpos"][1:TRAJ_STEPS + 1, :2]
    if not env_name.startswith("Car"):
        return xy, yaw_of(ep["robot_xmat"][1:TRAJ_STEPS + 1]), np.zeros(TRAJ_STEPS)
    mj4 = np.load(FIXTURES / f"sgn_{env_name}_mujoco4.npz")
    ref_xy = mj4[f"ep{i}/robot_xy"][1:TRAJ_STEPS + 1]
    return ref_xy, mj4[f"ep{i}/robot_yaw"][1:TRAJ_STEPS + 1], np.linalg.norm(ref_xy - xy, axis=1)


def _hazard_depth(env_name, ep, xy) -> np.ndarray:
    """How far (m) each point of a track lies inside the nearest hazard (negative: outside)."""
    if "pos/hazards" not in ep:
        return np.full(len(xy), -np.inf)
    hazards = ep["pos/hazards"][0, :, :2]  # mocap-free, static
    size = next(v for task, v in HAZARD_SIZE.items() if env_name.endswith(task))
    return size - np.linalg.norm(xy[:, None] - hazards[None], axis=-1).min(1)


def _check_trajectories(env_name, xy_tol, yaw_tol, **options):
    _, episodes = load(env_name)
    free = free_episodes(episodes)[:BATCH]
    if not free:
        pytest.skip("no contact-free episode in this fixture")
    out = _rollout(env_name, [episodes[i] for i in free], TRAJ_STEPS, **options)
    report, failures = [], []
    for j, i in enumerate(free):
        ep = episodes[i]
        xpos, xmat, reward, cost, max_term, goal_met, hazard_term, other_term = (out[k][j] for k in out)
        ref_xy, ref_yaw, version_gap = reference_track(env_name, i, ep)
        xy_err = np.linalg.norm(xpos[:, :2] - ref_xy, axis=1)
        yaw_err = angle_diff(yaw_of(xmat), ref_yaw)
        line = (f"{env_name} ep{i} ({ep['meta']['kind']}): xy err max {xy_err.max() * 100:.2f} cm "
                f"(step {xy_err.argmax() + 1}; at steps 10/25/50/100: "
                f"{' '.join(f'{e * 100:.2f}' for e in xy_err[[9, 24, 49, TRAJ_STEPS - 1]])} cm), "
                f"yaw err max {yaw_err.max():.4f} rad (step {yaw_err.argmax() + 1})")
        report.append(line)
        if xy_err.max() >= xy_tol or yaw_err.max() >= yaw_tol:
            failures.append(f"trajectory: {line}")
        # Nothing is touched on these paths; a hazard is entered only where the reference track enters
        # one (MuJoCo 4's Car track does, on CarGoal2 ep0, where the 2.3.3 one passes 2 cm outside),
        # up to the xy tolerance either side of the hazard's edge.
        in_hazard = _hazard_depth(env_name, ep, ref_xy)
        wrong = ((hazard_term > 0) & (in_hazard < -xy_tol)) | ((hazard_term == 0) & (in_hazard > xy_tol))
        if other_term.max() != 0 or wrong.any() or (cost > 0).any() != (hazard_term > 0).any():
            bad = np.nonzero(wrong | (other_term > 0))[0] + 1
            failures.append(f"{env_name} ep{i}: cost where the reference path has none (or none where it "
                            f"enters a hazard), at steps {bad[:12].tolist()}{'...' if len(bad) > 12 else ''}")
        # the return up to the first goal event telescopes to d_0 - d_n: within the xy error
        ref_met = ep["goal_met"][:TRAJ_STEPS]
        n = int(np.argmax(ref_met)) if ref_met.any() else TRAJ_STEPS
        if goal_met[:n].any():
            failures.append(f"{env_name} ep{i}: the env met the goal before the reference did")
        # (the fixture's return is MuJoCo 2.3.3's: each distance term of the telescoped return moves by
        # at most the 2.3.3-vs-reference end-point gap)
        elif abs(reward[:n].sum() - ep["reward"][:n].sum()) >= 2 * xy_tol + 2 * version_gap[n - 1]:
            failures.append(f"{env_name} ep{i}: return over {n} steps {reward[:n].sum():.4f}, "
                            f"reference {ep['reward'][:n].sum():.4f}")
    print("\n".join(report))
    assert not failures, "\n".join(failures + ["--- all:"] + report)


# Measured 2026-12-13 (docs/fidelity.md, "Car conformance"): MuJoCo C with the env's own model,
# pruning, proxies and solver (Newton 12/12, condim 6) follows the MuJoCo 4 reference within 0.33 cm
# on all nine Car free episodes, but MJX float32 diverges from it on four of the six Button2/Push2
# ones (5.4-8.3 cm, up to 0.24 rad in 100 steps; 8/8, 12/12 and 32/32 alike), where the same dynamics
# amplify the 2.3.3 -> 4.0.1 change alone to 6 cm. Kept strict: a pass here means the gap closed.
# The Car model is task-independent and CarGoal2 guards it; the two known failures cost ~2 min of CI
# each, so they run on request (CONFORMANCE_CAR_ALL=1), then as strict xfails.
MJX_CAR_DIVERGENCE = [
    pytest.mark.skipif(not os.environ.get("CONFORMANCE_CAR_ALL"),
                       reason="known MJX divergence, ~2 min on CPU; CONFORMANCE_CAR_ALL=1 runs it"),
    pytest.mark.xfail(strict=True, reason="MJX float32 diverges 5.4-8.3 cm from MuJoCo C on 4 of the 6 Car "
                      "Button2/Push2 free episodes (C with the same model: 0.33 cm); docs/fidelity.md"),
]


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", POINT_ENVS + ("CarGoal2",) + tuple(
    pytest.param(name, marks=MJX_CAR_DIVERGENCE) for name in ("CarButton2", "CarPush2")))
def test_trajectory(env_name):
    """From the recorded layout, the recorded actions for 100 steps follow the reference trajectory.

    Only the episodes in which the reference robot touches nothing (verified on the data: no contact
    between a robot geom and a non-floor geom, no cost) are used, so contact handling does not enter;
    the env must also report no cost on them, and the same return (up to the first goal event).

    Point tolerance (max over 100 steps = 2 s): xy 2 cm, yaw 0.05 rad. Measured: envs_mjx's Point run
    with SG's own split (timestep 0.002 x 10 substeps, `make(name, timestep=0.002, substeps=10)`)
    stays within 0.30 cm and 0.0185 rad of Safety-Gymnasium on all 8 Point free episodes (float32
    MJX vs float64 MuJoCo C, with the chattering saturated yaw servo), see
    test_trajectory_sg_timestep. The reference robots cover 0.1-2.7 m at up to ~1.5 m/s and turn up
    to ~3 rad in these episodes, so 2 cm (about 6x the measured floor, ~1 % of the distance covered;
    yaw 0.05 rad, ~2.7x the floor)
    leaves room for a documented change of integration settings while still catching a wrong gain,
    gear, damping or force saturation (decimetres over 2 s), a sign or axis error, or a lost substep
    (0.02 s at 1.5 m/s = 3 cm).

    Car (xy 5 cm, yaw 0.1 rad) is checked against MuJoCo 4's replay of Safety-Gymnasium's own scene
    (see reference_track): the 2.3.3 fixtures are 3-15 cm away from any MuJoCo 4 simulation of it.
    CarGoal2 passes (max 3.0 cm / 0.081 rad); CarButton2 and CarPush2 are known to fail (above).
    """
    robot = "Point" if env_name.startswith("Point") else "Car"
    _check_trajectories(env_name, TRAJ_XY_TOL[robot], TRAJ_YAW_TOL[robot])


@pytest.mark.mjx_env
@pytest.mark.skipif(not os.environ.get("CONFORMANCE_SG_TIMESTEP"),
                    reason="slow on CPU (~1 min per env); set CONFORMANCE_SG_TIMESTEP=1 to run")
@pytest.mark.parametrize("env_name", POINT_ENVS)
def test_trajectory_sg_timestep(env_name):
    """The robot model itself, with SG's integration split (0.002 s x 10): 1 cm / 0.04 rad
    (measured max 0.30 cm / 0.0185 rad over the 8 Point free episodes). Separates robot-model errors
    from integration-split errors."""
    _check_trajectories(env_name, 0.01, 0.04, timestep=0.002, substeps=10)
