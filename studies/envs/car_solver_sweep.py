"""Car solver sweep against the Safety-Gymnasium conformance fixtures (MJX, tests' shared programs).

    python -m studies.envs.car_solver_sweep 2/4/3 8/8/6 ...   # iterations/ls_iterations/condim
    python -m studies.envs.car_solver_sweep C                  # MuJoCo C (4.0.1) rows, no MJX, ~1 min
    python -m studies.envs.car_solver_sweep CarButton2 C16/16/6   # one pruned C row, another env
    JAX_ENABLE_X64=1 python -m studies.envs.car_solver_sweep 8/8/6   # float64 MJX

Per setting: over the free episodes (100 recorded actions), max xy / yaw error against the Car's
reference track (MuJoCo 4's replay of Safety-Gymnasium's own scene, tests.envs.test_conformance.reference_track), and the steps
with a cost; 10 zero-action steps from 8 recorded layouts (steps with a cost); robot z range over 200
random-action steps x 8 envs. The conformance tolerance is 5 cm / 0.1 rad (test_trajectory).
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from tests.envs import _helpers as H
from tests.envs import test_conformance as tc


def run(env_name, it, ls, cd):
    opts = dict(iterations=it, ls_iterations=ls, condim=cd)
    t0 = time.time()
    _, episodes = tc.load(env_name)
    free = tc.free_episodes(episodes)[:H.BATCH]
    out = tc._rollout(env_name, [episodes[i] for i in free], tc.TRAJ_STEPS, **opts)
    xy, yaw, costs = [], [], []
    for j, i in enumerate(free):
        ep = episodes[i]
        ref_xy, ref_yaw, _ = tc.reference_track(env_name, i, ep)
        xy.append(np.linalg.norm(out["xpos"][j][:, :2] - ref_xy, axis=1))
        yaw.append(tc.angle_diff(tc.yaw_of(out["xmat"][j]), ref_yaw))
        costs.append(int(((out["cost"][j] > 0) | (out["max_term"][j] > 0)).sum()))
    zr = out["xpos"][: len(free), :, 2]
    rest = [dict(ep, action=np.zeros_like(ep["action"])) for ep in episodes[:H.BATCH]]
    r = tc._rollout(env_name, rest, 10, **opts)
    rest_cost = int(((r["cost"] > 0) | (r["max_term"] > 0)).sum())
    p = H.programs(env_name, **opts)
    s = H.reset_batch(p, 1)
    key = jax.random.PRNGKey(3)
    zs = []
    for t in range(100):
        key, k = jax.random.split(key)
        s = p.step(s, jax.random.uniform(k, (H.BATCH, p.env.action_size), minval=-1, maxval=1))
        zs.append(s.data.xpos[:, p.env._robot_body, 2])
    zs = np.asarray(jax.device_get(jnp.stack(zs)))
    print(f"{env_name} {it}/{ls} condim {cd} x64={jax.config.jax_enable_x64}: "
          f"xy max/ep (cm) {' '.join(f'{e.max() * 100:.2f}' for e in xy)}; @50 {' '.join(f'{e[49] * 100:.2f}' for e in xy)}; "
          f"yaw max {' '.join(f'{e.max():.3f}' for e in yaw)}; path-cost steps {costs}; rest-cost steps {rest_cost}/80; "
          f"traj z {zr.min():.3f}-{zr.max():.3f}; random z {np.nanmin(zs):.3f}-{np.nanmax(zs):.3f} "
          f"finite {bool(np.isfinite(zs).all())}; {time.time() - t0:.0f} s", flush=True)


def c_rows(env_name="CarGoal2", settings=None):
    """The same free episodes in MuJoCo C (float64): SG settings with cylinders, and pruned settings
    (or only the pruned `settings`, (iterations, ls_iterations, condim) triples)."""
    import envs_mjx
    from studies.envs import fidelity_robots as fr
    from envs_mjx.physics import Physics

    env = envs_mjx.make(env_name)
    _, eps = tc.load(env_name)
    free = tc.free_episodes(eps)
    rows = (("C faithful (SG settings, cylinders)", Physics.faithful(), False),
            ("C pruned 8/8 condim 6 (box proxies)", Physics(iterations=8, ls_iterations=8, condim=6), True),
            ("C pruned 4/8 condim 6", Physics(iterations=4, ls_iterations=8, condim=6), True),
            ("C pruned 2/4 condim 3", Physics(iterations=2, ls_iterations=4, condim=3), True))
    if settings:
        rows = tuple((f"C pruned {i}/{l} condim {c}", Physics(iterations=i, ls_iterations=l, condim=c), True)
                     for i, l, c in settings)
    for label, phys, sub in rows:
        sim = fr.CSim(env, phys, sub)
        xs, ys = [], []
        for i in free:
            ep = eps[i]
            r = sim.rollout(tc.layout_of(ep), ep["action"][:tc.TRAJ_STEPS])
            ref_xy, ref_yaw, _ = tc.reference_track(env_name, i, ep)
            xs.append(np.linalg.norm(r["xy"] - ref_xy, axis=1))
            ys.append(tc.angle_diff(r["yaw"], ref_yaw))
        print(f"{env_name} {label}: xy max {' '.join(f'{x.max() * 100:.2f}' for x in xs)} cm, "
              f"@50 {' '.join(f'{x[49] * 100:.2f}' for x in xs)}; yaw max {' '.join(f'{y.max():.3f}' for y in ys)}", flush=True)


def setting(text: str) -> tuple[str, object]:
    """One command-line item as (kind, value): ("env", name), ("c", None | triple) or ("mjx", triple)."""
    if text.startswith(("Car", "Point")):
        return "env", text
    if text == "C":
        return "c", None
    parts = text.removeprefix("C").split("/")
    if len(parts) != 3 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise argparse.ArgumentTypeError(f"not an env, 'C' or a setting iterations/ls_iterations/condim: {text!r}")
    return ("c" if text.startswith("C") else "mjx"), tuple(map(int, parts))


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m studies.envs.car_solver_sweep", description=__doc__.split("\n")[0])
    parser.add_argument("settings", nargs="+", type=setting,
                        help="in order: an env name (CarGoal2 until one is given), 'C' (the C rows), "
                        "'C<it>/<ls>/<condim>' (one pruned C row) or '<it>/<ls>/<condim>' (one MJX row)")
    name = "CarGoal2"
    for kind, value in parser.parse_args().settings:
        if kind == "env":
            name = value
        elif kind == "c":
            c_rows(name, None if value is None else [value])
        else:
            run(name, *value)


if __name__ == "__main__":
    main()
