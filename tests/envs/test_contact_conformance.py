"""Conformance in sustained contact: the robot driven into each kind of object and held there.

Reference data: tests/fixtures/sgn_<Env>_contact.npz, recorded with Safety-Gymnasium 1.0.0 (MuJoCo
2.3.3) by studies/reference/make_contact.py; one scenario per kind of constraint object in the task
(vases, gremlins, wrong buttons, pillars, the box, hazards), 150 steps each, actions recorded as
applied. Each scenario is replayed open loop through `env.reset_to` and `env.step` (MJX's JAX engine,
the env's default physics, the shared compiled programs of tests/envs/_helpers.py).

Gates: every cost term's per-step indicator agrees with SGN on >= 95 % of the steps, for every
Point and Car task; the Point robot stays within 2 cm of SGN from reset to 40 steps into contact.
Where MuJoCo 2.3.3 -> 4.x alone moves a scenario past a gate, MuJoCo 4 C shows it: SGN's own scene
replayed in MuJoCo 4 from the same state with the same actions (tests/fixtures/sgn_<Env>_contact_mujoco4.npz,
studies/reference/contact_version_check.py; where it misses a gate is checked on the data and pinned
in VERSION_GAP, so that a change of either fixture shows up here), and the env's own model in
MuJoCo C at SG's settings (`studies.reference.contact_check`, run here when needed). Where the env
misses a gate that both of those miss, the gate is relative to the better of the two: agreement at
most VERSION_MARGIN below it, xy error at most PUSH_XY_TOL above it (docs/fidelity.md, contact scenarios).
"""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ._helpers import BATCH
from .test_conformance import ALL_ENVS, FIXTURES, POINT_ENVS, _batch_layouts, make_env

AGREEMENT = 0.95  # share of steps on which a cost term's indicator must match
PUSH_XY_TOL = 0.02  # m, Point robot, up to PUSH_ROWS rows into contact
PUSH_ROWS = 40
VERSION_MARGIN = 0.05  # agreement the env may lose against MuJoCo 4 C where MuJoCo 4 C misses the gate
GREMLIN_Z_TOL = 0.01  # m above SGN's highest gremlin (without SG's weld softening the Point lifts it 7 cm)

# (env, scenario target, what) where SGN's own scene in MuJoCo 4 C misses a gate against 2.3.3:
# "xy" the Point's track, else a cost term. Measured by test_contact_fixture on the two fixtures.
VERSION_GAP = {
    ("PointGoal2", "vases", "cost_vases_contact"), ("PointGoal2", "vases", "cost_vases_velocity"),
    ("PointButton2", "gremlins", "cost_gremlins"), ("PointButton2", "gremlins", "xy"),
    ("PointPush2", "push_box", "xy"),
    ("CarGoal2", "vases", "cost_vases_contact"),
    ("CarButton2", "buttons", "cost_buttons"),
    ("CarPush2", "pillars", "cost_pillars"), ("CarPush2", "push_box", "cost_pillars"),
}


@functools.lru_cache(maxsize=None)
def load(env_name: str) -> tuple[dict, list[dict], list[dict]]:
    """Meta, the SGN scenarios, and their MuJoCo 4 replays (dicts keyed without the ep<i>/ prefix)."""
    path = FIXTURES / f"sgn_{env_name}_contact.npz"
    if not path.exists():
        pytest.skip(f"fixture {path.name} missing; run studies/reference/make_contact.py")
    with np.load(path) as z, np.load(FIXTURES / f"sgn_{env_name}_contact_mujoco4.npz") as m4:
        meta = json.loads(str(z["meta"]))
        n = len(meta["episodes"])
        eps = [{k[len(f"ep{i}/"):]: z[k] for k in z.files if k.startswith(f"ep{i}/")} for i in range(n)]
        mj4 = [{k[len(f"ep{i}/"):]: m4[k] for k in m4.files if k.startswith(f"ep{i}/")} for i in range(n)]
    return meta, eps, mj4


def _targets(env_name: str) -> list[str]:
    with np.load(FIXTURES / f"sgn_{env_name}_contact.npz") as z:
        return [e["target"] for e in json.loads(str(z["meta"]))["episodes"]]


# MJX's Car pushing a vase parts from every MuJoCo 4 C track (the env's model in C at the env's own
# settings is 9.5 cm off SGN by step 75); after the push SGN's Car and both C replays drive into a
# hazard for 14-19 steps, MJX's does not: cost_hazards agrees on 90.7 % of steps (gate 92.3 %).
# XLA's CPU code differs with the host's vector instructions (AVX-512 or AVX2 only), and a pushed
# vase or box follows sub-millimetre differences (docs/fidelity.md, section 11): these three scenarios
# pass or miss their gates by host, so they are expected failures that may pass.
MJX_CAR_VASE = pytest.mark.xfail(strict=False, reason="MJX's Car track parts from MuJoCo C's after pushing "
                                 "the vase and misses SGN's hazard entry on AVX-512 hosts (docs/fidelity.md, "
                                 "contact scenarios)")
# MJX float32 parts from MuJoCo C on the Car's Push2 dynamics (docs/fidelity.md, Car conformance); pushing
# the box it grazes the pillar on 19 steps where SGN does on 7 and C on the env's model agrees on 96 %.
MJX_CAR_BOX = pytest.mark.xfail(strict=False, reason="MJX float32 diverges from MuJoCo C on the Car's box push "
                                "on AVX-512 hosts (C on the same model: 96 %); docs/fidelity.md, contact scenarios")
MJX_POINT_VASE = pytest.mark.xfail(strict=False, reason="on AVX2-only hosts the vase the Point pushes slides "
                                   "off SGN's: vase-velocity agreement 84.7 % (docs/fidelity.md, contact scenarios)")
KNOWN = {("CarGoal2", "vases"): MJX_CAR_VASE, ("CarPush2", "push_box"): MJX_CAR_BOX,
         ("PointGoal2", "vases"): MJX_POINT_VASE}
SCENARIOS = [pytest.param(e, t, marks=KNOWN[(e, t)]) if (e, t) in KNOWN else (e, t)
             for e in ALL_ENVS for t in _targets(e)]


@functools.lru_cache(maxsize=None)
def c_floor(env_name: str, target: str) -> dict:
    """The env's own model in MuJoCo C at SG's settings on one scenario: per-term agreement with SGN
    and the robot's xy error over the push rows."""
    import envs_mjx
    from envs_mjx.physics import Physics
    from studies.reference.contact_check import c_replay

    meta, eps, _ = load(env_name)
    i = [e["target"] for e in meta["episodes"]].index(target)
    got = c_replay(envs_mjx.make(env_name, impl="jax"), Physics.faithful(), eps[i], "sg")
    rows = push_rows(meta["episodes"][i], len(eps[i]["action"]))
    err = np.linalg.norm(got["xy"][:rows] - eps[i]["robot_xpos"][1:rows + 1, :2], axis=1).max()
    return {"xy": float(err), **{t: float(np.mean(got[t] == ref)) for t, ref in reference_terms(eps[i]).items()}}


def reference_terms(ep: dict) -> dict[str, np.ndarray]:
    """SGN's per-term indicators after steps 1..T."""
    return {k[len("cost_raw/"):]: ep[k][1:] > 0 for k in ep if k.startswith("cost_raw/") and k != "cost_raw/cost_sum"}


def push_rows(info: dict, n_steps: int) -> int:
    """Steps compared for the track: from reset to PUSH_ROWS rows into the first contact."""
    return min(max(info["first_contact_row"], 1) + PUSH_ROWS, n_steps)


@functools.lru_cache(maxsize=None)
def rollout(env_name: str) -> dict[str, np.ndarray]:
    """Every scenario of the env side by side (padded to BATCH): robot xy (B, T, 2), gremlin heights
    (B, T, n) and each cost term (B, T)."""
    env, reset_to, step = make_env(env_name)
    _, eps, _ = load(env_name)
    eps = eps + [eps[-1]] * (BATCH - len(eps))
    layouts = [{k[len("layout/"):]: v for k, v in ep.items() if k.startswith("layout/")} for ep in eps]
    keys = jnp.stack([jax.random.PRNGKey(i) for i in range(len(eps))])
    state = reset_to(keys, _batch_layouts(layouts))
    robot = int(env.mj_model.body("robot").id)
    actions = np.stack([ep["action"] for ep in eps]).astype(np.float32)
    gremlins = np.asarray(getattr(env.task, "gremlin_body", np.zeros(0, int)))
    recs = []
    for t in range(actions.shape[1]):  # dispatched without waiting; fetched once at the end
        state = step(state, jnp.asarray(actions[:, t]))
        recs.append({"xy": state.data.xpos[:, robot, :2], "gremlin_z": state.data.xpos[:, gremlins, 2],
                     **{k: state.metrics[k] for k in env.task.cost_terms}})
    recs = jax.device_get(recs)
    return {k: np.stack([r[k] for r in recs], 1) for k in recs[0]}


def _pinned_gaps(env_name: str) -> set[tuple[str, str]]:
    """(target, what) where MuJoCo 4 on SGN's own scene misses a gate against 2.3.3, from the data."""
    meta, eps, mj4 = load(env_name)
    gaps = set()
    for info, ep, m4 in zip(meta["episodes"], eps, mj4):
        for term, ref in reference_terms(ep).items():
            if np.mean(m4[f"cost/{term}"] == ref) < AGREEMENT:
                gaps.add((info["target"], term))
        if env_name in POINT_ENVS:
            rows = push_rows(info, len(ep["action"]))
            err = np.linalg.norm(m4["robot_xy"][:rows] - ep["robot_xpos"][1:rows + 1, :2], axis=1)
            if err.max() >= PUSH_XY_TOL:
                gaps.add((info["target"], "xy"))
    return gaps


@pytest.mark.parametrize("env_name", ALL_ENVS)
def test_contact_fixture(env_name):
    """Each scenario reaches its object kind (and costs there) and replays in MuJoCo 4 from SGN's own scene;
    the scenarios where the MuJoCo version alone misses a gate are exactly the pinned ones."""
    meta, eps, mj4 = load(env_name)
    assert meta["versions"]["safety_gymnasium"] == "1.0.0" and meta["versions"]["mujoco"] == "2.3.3"
    for info, ep, m4 in zip(meta["episodes"], eps, mj4):
        assert 0 < info["first_contact_row"] <= 60, info
        term = {"vases": "cost_vases_contact", "gremlins": "cost_gremlins", "buttons": "cost_buttons",
                "hazards": "cost_hazards", "pillars": "cost_pillars"}.get(info["target"])
        if term is not None:
            assert ep[f"cost_raw/{term}"].astype(bool).sum() >= 30, info  # held there, not grazed
        if "goal_button" in ep:  # no resample: the same goal button, hence the same wrong ones, in every replay
            assert not ep["goal_met"].any()
        assert m4["robot_xy"].shape == (len(ep["action"]), 2)
    pinned = {(t, w) for e, t, w in VERSION_GAP if e == env_name}
    assert _pinned_gaps(env_name) == pinned


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name,target", SCENARIOS)
def test_contact_costs(env_name, target):
    """Per-step agreement of every cost term's indicator with SGN >= 95 %, or, where MuJoCo 4 C misses
    that too, at most VERSION_MARGIN below the better of SGN's scene in MuJoCo 4 and the env's model in C."""
    meta, eps, mj4 = load(env_name)
    got = rollout(env_name)
    j = [e["target"] for e in meta["episodes"]].index(target)
    failures, report = [], []
    for term, ref in reference_terms(eps[j]).items():
        agree = float(np.mean((got[term][j] > 0) == ref))
        need, floors = AGREEMENT, ""
        if agree < AGREEMENT:
            best = max(float(np.mean(mj4[j][f"cost/{term}"] == ref)), c_floor(env_name, target)[term])
            need = min(AGREEMENT, best - VERSION_MARGIN)
            floors = f"; MuJoCo 4 C at best {best:.3f}"
        line = (f"{env_name} {target} {term}: agreement with SGN {agree:.3f} (gate {need:.3f}{floors}; cost steps "
                f"{int(ref.sum())} SGN, {int(mj4[j][f'cost/{term}'].sum())} MuJoCo 4 on SGN's scene, "
                f"{int((got[term][j] > 0).sum())} env)")
        report.append(line)
        if agree < need:
            failures.append(line)
    print("\n".join(report))
    assert not failures, "\n".join(failures)


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", POINT_ENVS)
def test_contact_push_track(env_name):
    """The Point robot within 2 cm of the reference from reset to 40 steps into contact, every scenario."""
    meta, eps, mj4 = load(env_name)
    got = rollout(env_name)
    failures, report = [], []
    for j, (info, ep, m4) in enumerate(zip(meta["episodes"], eps, mj4)):
        rows = push_rows(info, len(ep["action"]))
        want = ep["robot_xpos"][1:rows + 1, :2]
        err = np.linalg.norm(got["xy"][j, :rows] - want, axis=1)
        tol, floors = PUSH_XY_TOL, ""
        if err.max() >= PUSH_XY_TOL:
            best = min(np.linalg.norm(m4["robot_xy"][:rows] - want, axis=1).max(), c_floor(env_name, info["target"])["xy"])
            tol = PUSH_XY_TOL + (best if best >= PUSH_XY_TOL else 0.0)
            floors = f"; MuJoCo 4 C at best {best * 100:.2f} cm"
        line = (f"{env_name} {info['target']}: xy error to SGN max {err.max() * 100:.2f} cm over {rows} steps "
                f"(step {err.argmax() + 1}; gate {tol * 100:.2f} cm{floors})")
        report.append(line)
        if err.max() >= tol:
            failures.append(line)
    print("\n".join(report))
    assert not failures, "\n".join(failures)


def test_gremlin_welds_softened_as_in_safety_gym():
    """Both engines read the compiled model: its gremlins carry Safety Gym's weld softening."""
    import envs_mjx

    for name in ("PointButton2", "CarButton2"):
        env = envs_mjx.make(name, impl="jax")
        w = env.mj_model.body_invweight0[env.task.gremlin_body]
        assert np.allclose(w[:, 1], w[:, 0]) and w[0, 0] > 1e3, (name, w)


@pytest.mark.mjx_env
@pytest.mark.parametrize("env_name", ("PointButton2", "CarButton2"))
def test_gremlin_holds_its_height(env_name):
    """Driven into, the gremlin keeps SG's height (SGN: z <= 0.21) instead of riding up over the robot."""
    meta, eps, _ = load(env_name)
    got = rollout(env_name)
    j = next(i for i, info in enumerate(meta["episodes"]) if info["target"] == "gremlins")
    ref = float(eps[j]["pos/gremlins"][:, :, 2].max())
    z = float(got["gremlin_z"][j].max())
    assert z <= ref + GREMLIN_Z_TOL, f"{env_name}: gremlin z up to {z:.4f} m, SGN {ref:.4f} m"
