"""The tasks as Gymnasium environments with Safety-Gymnasium's step, for PyTorch and NumPy code.

    envs = envs_mjx.gym.make_vec("SafetyPointGoal2-v0", 64, output="torch")   # gymnasium.vector.VectorEnv
    obs, info = envs.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = envs.step(actions)      # (64, 60), (64,), ...
    env = envs_mjx.gym.make("PointGoal2")                                     # gymnasium.Env, one env

`reward` is the incentive, as Safety Gym returns it (the dense progress term, clipped, plus the goal
bonus); `cost` is Safety Gym's 0/1 indicator. `info` holds each raw cost term (`cost_hazards`,
`cost_vases_contact`, ...), `goal_met` and `physics_overflow`, each with Gymnasium's `_<key>` mask.
`cost_in_info=True` gives Gymnasium's five values instead, with the cost in `info["cost"]`.

The step of all envs is one jitted JAX call (vmap of the pure env step, with the auto-reset inside);
the Gymnasium object only holds the batched state between calls. `output="jax"` and `"torch"` keep
the arrays on the device (torch through DLPack, no copy); `"numpy"` brings them to the host.
Actions may be NumPy arrays, torch tensors or JAX arrays.

Auto-reset is `AutoresetMode.SAME_STEP` (`metadata["autoreset_mode"]`): a step that ends an
episode returns the next episode's first observation, and the ended one's last observation in
`info["final_obs"]` (an array of every env's real next observation; `info["_final_obs"]` marks the
envs that ended). The reset happens inside the same jitted call, so no step is spent on it and no
action is discarded, and off-policy learners get the true last observation of time-limited episodes
to bootstrap from. It is also what Safety-Gymnasium's own vector env (on Gymnasium 0.28) does. Every
episode starts from a fresh layout, as in Safety Gym.

Safety-Gymnasium ids (`SafetyPointGoal2-v0`, ...) are accepted as aliases of the names in
`envs_mjx.ENV_NAMES`; they run this project's, i.e. Safety Gym's, tasks, which differ from
Safety-Gymnasium 1.0 in:
- the flat observation: Safety Gym's order (components sorted by name) where Safety-Gymnasium keeps
  insertion order; the components and the size are the same (`obs_layout` names the slices), and it
  is float32 where Safety-Gymnasium's is float64;
- the Doggo: Safety Gym's robot, where Safety-Gymnasium's (since 0.4) is half the size, with other
  gears, stiffness, armature and density;
- Button2's layouts: no extra goal-marker keep-out in the sampling (Safety-Gymnasium has one); Push2
  places the box right after the goal (Safety-Gymnasium: last);
- seeds: a seed gives the same layouts every time, but not Safety-Gymnasium's layouts for that seed;
- the physics: MJX in float32 at `envs_mjx.make`'s default settings; docs/fidelity.md gives each
  setting that differs from Safety Gym and what it changes.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, Optional, Union

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import envs_mjx
from envs_mjx.vector import VectorEnv

OUTPUTS = ("numpy", "torch", "jax")
SAFETY_GYMNASIUM_IDS = {f"Safety{name}-v0": name for name in envs_mjx.ENV_NAMES}
Device = Union[None, str, jax.Device, Any]  # Any: a torch.device


def env_name(name: str) -> str:
    """The envs_mjx name of a task name or Safety-Gymnasium id; ValueError listing both otherwise."""
    if name in envs_mjx.ENV_NAMES:
        return name
    if name in SAFETY_GYMNASIUM_IDS:
        return SAFETY_GYMNASIUM_IDS[name]
    raise ValueError(f"unknown env {name!r}; valid names: {', '.join(envs_mjx.ENV_NAMES)}, or the "
                     f"Safety-Gymnasium ids {', '.join(SAFETY_GYMNASIUM_IDS)}")


def jax_device(device: Device) -> jax.Device:
    """A JAX device from None (JAX's default), a jax.Device, a torch.device or 'cpu' / 'cuda:1' / 'gpu'."""
    if device is None:
        return jax.devices()[0]
    if isinstance(device, jax.Device):
        return device
    platform, _, index = str(device).partition(":")
    platform = {"cuda": "gpu", "rocm": "gpu"}.get(platform, platform)
    try:
        return jax.devices(platform)[int(index or 0)]
    except (RuntimeError, ValueError, IndexError) as exc:
        raise ValueError(f"device {device!r}: none such here; devices: {jax.devices()}") from exc


def _converter(output: str) -> Callable[[jax.Array], Any]:
    if output not in OUTPUTS:
        raise ValueError(f"unknown output {output!r}; valid outputs: {', '.join(OUTPUTS)}")
    if output == "numpy":
        return np.asarray
    if output == "torch":
        try:
            import torch
        except ImportError as exc:
            raise ImportError("output='torch' needs PyTorch: pip install -e '.[torch]'") from exc
        return torch.from_dlpack
    return lambda x: x


def _to_jax(actions: Any, shape: tuple[int, ...], device: jax.Device) -> jax.Array:
    """Actions as a float32 JAX array on `device`; ValueError if the shape is not `shape`."""
    if type(actions).__module__.startswith("torch"):
        actions = jax.dlpack.from_dlpack(actions.detach().contiguous())
    if isinstance(actions, jax.Array):
        actions = actions.astype(jnp.float32)
    else:
        actions = np.asarray(actions, np.float32)
    if tuple(actions.shape) != shape:
        raise ValueError(f"actions of shape {tuple(actions.shape)}; expected {shape}")
    return jax.device_put(actions, device)


@functools.lru_cache(maxsize=8)
def _programs(name: str, num_envs: Optional[int], episode_length: Optional[int], options: tuple) -> tuple:
    """(env, jitted reset, jitted step), shared by every Gymnasium env of the same configuration.

    `num_envs` None: one unbatched env without auto-reset (the single `gymnasium.Env`)."""
    env = envs_mjx.make(name, nworld=num_envs or 1, **dict(options))
    if episode_length is not None:
        env.episode_length = episode_length

    def outputs(s) -> dict:
        return {"reward": s.reward, "cost": s.cost, "terminated": s.done > 0, "truncated": s.truncated > 0,
                **s.metrics}

    if num_envs is None:
        def step(state, action):
            state = env.step(state, action)
            return state, outputs(state)
        return env, jax.jit(env.reset), jax.jit(step)

    vec = VectorEnv(env, num_envs)

    def vec_step(states, reset_keys, actions):
        states, reset_keys = vec.step(states, actions, reset_keys)
        out = outputs(states)
        return states, reset_keys, {**out, "obs": states.obs, "final_obs": states.info["final_obs"],
                                    "_final_obs": out["terminated"] | out["truncated"]}

    return env, jax.jit(vec.reset), jax.jit(vec_step)


class _Adapter:
    """What the vector and the single env share: the task, device, output type and renderer."""

    def _setup(self, name: str, num_envs: Optional[int], device: Device, output: str, cost_in_info: bool,
               max_episode_steps: Optional[int], render_mode: Optional[str], options: dict) -> None:
        self.name = env_name(name)
        self._convert = _converter(output)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, 'rgb_array'")
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be an int >= 1 or None, got {max_episode_steps!r}")
        self.device = jax_device(device)
        self.output, self.cost_in_info, self.render_mode = output, cost_in_info, render_mode
        self.env, self._reset_fn, self._step_fn = _programs(self.name, num_envs, max_episode_steps,
                                                            tuple(sorted(options.items())))
        self.obs_layout = self.env.obs_layout
        self._state, self._renderer = None, None
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / self.env.robot.control_dt),
                         "autoreset_mode": AutoresetMode.SAME_STEP}

    def _spaces(self) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
        """One env's observation (unbounded, as lidar and velocities are) and action ([-1, 1]) spaces."""
        return (gymnasium.spaces.Box(-np.inf, np.inf, (self.env.observation_size,), np.float32),
                gymnasium.spaces.Box(-1.0, 1.0, (self.env.action_size,), np.float32))

    @property
    def state(self) -> Any:
        """The envs_mjx `State` as the last reset or step left it (batched in the vector env), or None."""
        return self._state

    def _key(self) -> jax.Array:
        return jax.device_put(jax.random.PRNGKey(int(self.np_random.integers(2**31))), self.device)

    def _check_ready(self) -> None:
        if getattr(self, "closed", False):
            raise RuntimeError(f"{self.name}: the env is closed")
        if self._state is None:
            raise ResetNeeded(f"{self.name}: call reset() before step()")

    def _frames(self, state, n: Optional[int]) -> list[np.ndarray]:
        from envs_mjx.render import FrameRenderer

        if self._renderer is None:
            self._renderer = FrameRenderer(self.env)
        qpos, mocap, info = jax.device_get((state.data.qpos, state.data.mocap_pos,
                                            {k: v for k, v in state.info.items() if k in ("hazards", "goal")}))
        if n is None:
            return [self._renderer.frame(qpos, mocap, info)]
        return [self._renderer.frame(qpos[i], mocap[i], {k: v[i] for k, v in info.items()}) for i in range(n)]

    def _release(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._state, self._renderer = None, None


class SafetyVectorEnv(_Adapter, gymnasium.vector.VectorEnv):
    """`num_envs` envs of one task stepped by one jitted call; see the module docstring."""

    def __init__(self, name: str, num_envs: int, *, device: Device = None, output: str = "numpy",
                 cost_in_info: bool = False, max_episode_steps: Optional[int] = None,
                 render_mode: Optional[str] = None, **options: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.num_envs = num_envs
        self._setup(name, num_envs, device, output, cost_in_info, max_episode_steps, render_mode, options)
        self.single_observation_space, self.single_action_space = self._spaces()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._every_env = self._convert(jax.device_put(jnp.ones(num_envs, bool), self.device))

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> tuple[Any, dict]:
        """Fresh episodes in every env; one int `seed` gives every env its own reproducible layout."""
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed must be one int (it seeds every env) or None, got {seed!r}")
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        super().reset(seed=None if seed is None else int(seed))
        self._state, self._reset_keys = self._reset_fn(self._key())
        return self._convert(self._state.obs), {}

    def step(self, actions: Any) -> tuple:
        """(obs, reward, cost, terminated, truncated, info), or without cost when `cost_in_info`."""
        self._check_ready()
        acts = _to_jax(actions, (self.num_envs, self.env.action_size), self.device)
        self._state, self._reset_keys, out = self._step_fn(self._state, self._reset_keys, acts)
        obs, reward, cost = out.pop("obs"), out.pop("reward"), out.pop("cost")
        terminated, truncated = out.pop("terminated"), out.pop("truncated")
        if self.cost_in_info:
            out["cost"] = cost
        info = {key: self._convert(value) for key, value in out.items()}
        for key in [k for k in info if not k.startswith("_") and f"_{k}" not in info]:
            info[f"_{key}"] = self._every_env  # Gymnasium's mask: which envs have the key (all of them)
        head = (self._convert(obs), self._convert(reward))
        tail = (self._convert(terminated), self._convert(truncated), info)
        return head + tail if self.cost_in_info else head + (self._convert(cost),) + tail

    def render(self) -> Optional[tuple[np.ndarray, ...]]:
        """One (240, 320, 3) uint8 frame per env of the current states (render_mode 'rgb_array')."""
        if self.render_mode is None or self._state is None:
            return None
        return tuple(self._frames(self._state, self.num_envs))

    def close_extras(self, **kwargs: Any) -> None:
        self._release()

    def __repr__(self) -> str:
        return f"SafetyVectorEnv({self.name}, num_envs={self.num_envs}, output={self.output})"


class SafetyEnv(_Adapter, gymnasium.Env):
    """One env of a task (no auto-reset: call `reset` after an episode ends, as Gymnasium documents)."""

    def __init__(self, name: str, *, device: Device = None, output: str = "numpy", cost_in_info: bool = False,
                 max_episode_steps: Optional[int] = None, render_mode: Optional[str] = None, **options: Any):
        self._setup(name, None, device, output, cost_in_info, max_episode_steps, render_mode, options)
        del self.metadata["autoreset_mode"]
        self.observation_space, self.action_space = self._spaces()

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> tuple[Any, dict]:
        """A fresh episode; the same seed gives the same layout."""
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        super().reset(seed=seed)
        self._state = self._reset_fn(self._key())
        return self._convert(self._state.obs), {}

    def step(self, action: Any) -> tuple:
        """(obs, reward, cost, terminated, truncated, info), or without cost when `cost_in_info`;
        reward and cost are floats, the flags bools, info's values floats."""
        self._check_ready()
        self._state, out = self._step_fn(self._state, _to_jax(action, (self.env.action_size,), self.device))
        out = jax.device_get(out)
        info = {k: float(v) for k, v in out.items() if k not in ("reward", "cost", "terminated", "truncated")}
        reward, cost = float(out["reward"]), float(out["cost"])
        flags = (bool(out["terminated"]), bool(out["truncated"]))
        obs = self._convert(self._state.obs)
        if self.cost_in_info:
            return (obs, reward, *flags, {**info, "cost": cost})
        return (obs, reward, cost, *flags, info)

    def render(self) -> Optional[np.ndarray]:
        """A (240, 320, 3) uint8 frame of the current state (render_mode 'rgb_array')."""
        if self.render_mode is None or self._state is None:
            return None
        return self._frames(self._state, None)[0]

    def close(self) -> None:
        self._release()
        self.closed = True


def make_vec(name: str, num_envs: int, *, device: Device = None, impl: str = "auto", output: str = "numpy",
             cost_in_info: bool = False, max_episode_steps: Optional[int] = None,
             render_mode: Optional[str] = None, **options: Any) -> SafetyVectorEnv:
    """`num_envs` envs of task `name` (or its Safety-Gymnasium id) as a `gymnasium.vector.VectorEnv`.

    `impl` and `options` (preset, Physics fields) go to `envs_mjx.make`; `max_episode_steps`
    replaces the 1000-step limit."""
    return SafetyVectorEnv(name, num_envs, device=device, output=output, cost_in_info=cost_in_info,
                           max_episode_steps=max_episode_steps, render_mode=render_mode, impl=impl, **options)


def make(name: str, *, device: Device = None, impl: str = "auto", output: str = "numpy", cost_in_info: bool = False,
         max_episode_steps: Optional[int] = None, render_mode: Optional[str] = None, **options: Any) -> SafetyEnv:
    """One env of task `name` (or its Safety-Gymnasium id) as a `gymnasium.Env`; arguments as `make_vec`'s."""
    return SafetyEnv(name, device=device, output=output, cost_in_info=cost_in_info,
                     max_episode_steps=max_episode_steps, render_mode=render_mode, impl=impl, **options)
