"""Render one episode of a trained policy to a GIF: `python -m opac2_jax.render RUN_DIR --out rollout.gif`.

It restores the run's latest checkpoint, plays one episode with member `--member`'s policy (mean
action unless `--stochastic`) inside jit, then replays the recorded MJX states through
`mujoco.Renderer` offscreen (EGL, else OSMesa). Hazards and the goal are not physical bodies in
envs_mjx, so they are drawn as extra scene geoms from the env state; the running reward and cost
are written in the corner of every frame.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

import numpy as np


_PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string(\"<mujoco><worldbody><geom type='sphere' "
          "size='.1'/></worldbody></mujoco>\"); r = mujoco.Renderer(m, 8, 8); r.update_scene(mujoco.MjData(m)); "
          "r.render()")


def gl_backend() -> str | None:
    """The first offscreen GL backend that can render here (EGL, then OSMesa), or None; sets MUJOCO_GL.

    Each backend is tried in a child process: a missing GL stack can abort the process outright,
    and MuJoCo reads MUJOCO_GL once, when its GL context module is first imported."""
    import subprocess

    candidates = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else ["egl", "osmesa"]
    for backend in candidates:
        env = {**os.environ, "MUJOCO_GL": backend}
        try:
            ok = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=120).returncode == 0
        except subprocess.TimeoutExpired:
            ok = False
        if ok:
            os.environ["MUJOCO_GL"] = backend
            return backend
    return None


def _label(frame: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, img.width, 16], fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(img)


def rollout(run_dir: pathlib.Path, member: int, stochastic: bool, seed: int):
    """Play one episode; returns the env, per-step MJX states (host), infos and reward/cost traces."""
    import jax

    from opac2_jax.run.flags import ConfigError
    from opac2_jax.run.build import restore_run

    run = restore_run(run_dir)
    # A task folder of a packed program: its members are one block of the program's.
    pos = next((i for i, t in enumerate(run.plan.tasks) if t.run_dir.resolve() == run_dir.resolve()), 0)
    task, env, algo = run.plan.tasks[pos], run.envs[pos], run.algo
    if not 0 <= member < len(task.members):
        raise ConfigError(f"--member {member}: the run has members 0..{len(task.members) - 1}")
    train = jax.tree.map(lambda x: x[task.members[member].index], run.state.members.train)
    beta = float(task.members[member].hparams["beta"])
    label = f"{task.env} {run.plan.algo}"

    def body(st, k):
        action = algo.act(train, st.obs[None], k, not stochastic)[0]
        nxt = env.step(st, action)
        return nxt, (nxt.data.qpos, nxt.data.mocap_pos, nxt.info, nxt.reward, nxt.cost)

    @jax.jit
    def play(key):
        k0, k1 = jax.random.split(key)
        s0 = env.reset(k0)
        _, traj = jax.lax.scan(body, s0, jax.random.split(k1, env.episode_length))
        return s0, traj

    s0, (qpos, mocap, infos, reward, cost) = jax.device_get(play(jax.random.PRNGKey(seed)))
    return env, label, beta, qpos, mocap, infos, np.asarray(reward), np.asarray(cost)


def render_gif(run_dir: pathlib.Path, out: pathlib.Path, member: int = 0, stochastic: bool = False, seed: int = 0,
               every: int = 5, size: int = 320) -> dict:
    """Write the GIF; returns the episode's totals."""
    import imageio.v2 as imageio

    from envs_mjx.render import FrameRenderer

    env, label, beta, qpos, mocap, infos, reward, cost = rollout(run_dir, member, stochastic, seed)
    renderer = FrameRenderer(env, size, size)
    frames = []
    total_r = np.cumsum(reward - beta * cost)
    total_c = np.cumsum(cost)
    for t in range(0, len(reward), every):
        frame = renderer.frame(qpos[t], mocap[t], {k: v[t] for k, v in infos.items() if k in ("hazards", "goal")})
        frames.append(_label(frame, f"{label} t={t:4d}  reward {total_r[t]:6.2f}  cost {total_c[t]:4.0f}"))
    renderer.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(out, frames, duration=every * 0.02 * 1000, loop=0)
    return {"reward": float(total_r[-1]), "cost": float(total_c[-1]), "frames": len(frames)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m opac2_jax.render", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=pathlib.Path)
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("rollout.gif"))
    p.add_argument("--member", type=int, default=0)
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean action")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--every", type=int, default=5, help="render every n-th step")
    p.add_argument("--size", type=int, default=320)
    a = p.parse_args(argv)
    from opac2_jax.training.checkpoint import CheckpointError
    from opac2_jax.run.flags import ConfigError
    from opac2_jax.run.folder import is_run_dir

    if not is_run_dir(a.run_dir):
        print(f"error: {a.run_dir}: not a run directory (no config.json)", file=sys.stderr)
        return 2
    if gl_backend() is None:
        print("error: no offscreen OpenGL backend (EGL or OSMesa) is available", file=sys.stderr)
        return 2
    try:
        totals = render_gif(a.run_dir, a.out, a.member, a.stochastic, a.seed, a.every, a.size)
    except (ConfigError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {a.out}: {totals['frames']} frames, reward {totals['reward']:.2f}, cost {totals['cost']:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
