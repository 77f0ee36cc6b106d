"""The tasks as Gymnasium environments with Safety-Gymnasium's step, for PyTorch and NumPy code.

    envs = envs_mjx.gym.make_vec("SafetyPointGoal2-v0", 64, output="torch")   # gymnasium.vector.VectorEnv
    obs, info = envs.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = envs.step(actions)      # (64, 60), (64,), ...
    env = envs_mjx.gym.make("PointGoal2")                                     # gymnasium.Env, one env
    sb3_envs = envs_mjx.gym.SB3VecEnv(envs_mjx.gym.make_vec("PointGoal2", 64))  # stable-baselines3's VecEnv

`reward` is the incentive, as Safety Gym returns it (the dense progress term, clipped, plus the goal
bonus); `cost` is Safety Gym's 0/1 indicator. `info` holds each raw cost term (`cost_hazards`,
`cost_vases_contact`, ...), `goal_met`, `physics_overflow` and `cost_exception` (1 where MuJoCo
would have refused the step: the episode ends with reward -10 and cost 0, as in Safety Gym;
docs/fidelity.md section 12), each with Gymnasium's `_<key>` mask.
`cost_in_info=True` gives Gymnasium's five values instead, with the cost in `info["cost"]` (what
Gymnasium's wrappers, torchrl and skrl unpack).

The step of all envs is one jitted JAX call (vmap of the pure env step, with the auto-reset inside);
the Gymnasium object only holds the batched state between calls. Every array handed out belongs to
the caller: the program returns buffers of their own, never the state's, which `"numpy"` copies
into writable host arrays, `"torch"` wraps through DLPack without a copy and `"jax"` returns as
they are. Actions may be NumPy arrays, torch tensors or JAX arrays.

Auto-reset (`autoreset_mode`, also `metadata["autoreset_mode"]`), inside the jitted step in each mode:
- `AutoresetMode.SAME_STEP` (the default; what Safety-Gymnasium's vector env does, on Gymnasium
  0.28): a step that ends an episode returns the next episode's first observation, and the ended
  one's last observation in `info["final_obs"]` (an array of every env's real next observation;
  `info["_final_obs"]` marks the envs that ended). No step is spent on the reset and no action is
  discarded, and off-policy learners get the true last observation of time-limited episodes.
- `AutoresetMode.NEXT_STEP` (Gymnasium's own default, which its observation wrappers need): a step
  that ends an episode returns that episode's last observation; the next step ignores the env's
  action and returns the new episode's first observation, with reward and cost 0, flags false.
- `AutoresetMode.DISABLED`: no reset in `step`; `reset(options={"reset_mask": mask})` restarts
  the envs of the mask, the others keep their episodes.
Every episode starts from a fresh layout, as in Safety Gym.

`call`, `get_attr` and `set_attr` are Gymnasium's: the envs share one configuration, so each call
gives `num_envs` equal values (`call("render")`: one frame per env), and `set_attr` takes one value
for all. Making an env turns on train.py's persistent compilation cache (`use_compilation_cache`)
unless the process chose a cache directory or turned the cache off.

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
from typing import Any, Callable, Optional, Sequence, Union

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.envs.registration import EnvSpec
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import envs_mjx
from envs_mjx import vector
from envs_mjx.vector import VectorEnv

OUTPUTS = ("numpy", "torch", "jax")
SAFETY_GYMNASIUM_IDS = {f"Safety{name}-v0": name for name in envs_mjx.ENV_NAMES}
Device = Union[None, str, jax.Device, Any]  # Any: a torch.device
_MODES = {AutoresetMode.SAME_STEP: vector.SAME_STEP, AutoresetMode.NEXT_STEP: vector.NEXT_STEP,
          AutoresetMode.DISABLED: vector.DISABLED}
SETTABLE = ("render_mode",)  # the existing attributes set_attr may change (it may also add new ones)


def env_name(name: str) -> str:
    """The envs_mjx name of a task name or Safety-Gymnasium id; ValueError listing both otherwise."""
    if name in envs_mjx.ENV_NAMES:
        return name
    if name in SAFETY_GYMNASIUM_IDS:
        return SAFETY_GYMNASIUM_IDS[name]
    raise ValueError(f"unknown env {name!r}; valid names: {', '.join(envs_mjx.ENV_NAMES)}, or the "
                     f"Safety-Gymnasium ids {', '.join(SAFETY_GYMNASIUM_IDS)}")


def _autoreset_mode(mode: Union[AutoresetMode, str]) -> AutoresetMode:
    """Gymnasium's `AutoresetMode` from itself or its name ('same_step', 'NEXT_STEP', ...)."""
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str) and mode.upper() in AutoresetMode.__members__:
        return AutoresetMode[mode.upper()]
    raise ValueError(f"unknown autoreset_mode {mode!r}; valid: AutoresetMode.SAME_STEP, NEXT_STEP, DISABLED "
                     "(or 'same_step', 'next_step', 'disabled')")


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


def use_compilation_cache(path: Optional[str] = None) -> Optional[str]:
    """Turns on train.py's persistent compilation cache unless the process already chose one, so a
    fresh process loads the reset and step programs instead of compiling them again.

    A cache directory set before (`JAX_COMPILATION_CACHE_DIR`, `jax.config.update(...)`) is kept,
    and so is a cache turned off (`JAX_ENABLE_COMPILATION_CACHE=false`). Otherwise the folder is
    train.py's (`envs_mjx.compile_cache`): `path` (a folder, or "off") as its
    `--compile-cache`, else `$OPAC2_JAX_CACHE_DIR`, else `~/.cache/opac2-jax/xla`. Returns the
    directory in use, or None."""
    if jax.config.jax_enable_compilation_cache and not jax.config.jax_compilation_cache_dir:
        from envs_mjx import compile_cache

        compile_cache.enable(compile_cache.AUTO if path is None else str(path))
    if not jax.config.jax_enable_compilation_cache:
        return None
    return jax.config.jax_compilation_cache_dir


def _converter(output: str) -> Callable[[dict], dict]:
    """How the program's output arrays (buffers of their own, never the state's) become the caller's."""
    if output not in OUTPUTS:
        raise ValueError(f"unknown output {output!r}; valid outputs: {', '.join(OUTPUTS)}")
    if output == "numpy":  # a host copy: JAX's host views of its buffers are read-only
        return lambda out: {k: np.array(v) for k, v in jax.device_get(out).items()}
    if output == "torch":
        try:
            import torch
        except ImportError as exc:
            raise ImportError("output='torch' needs PyTorch: pip install -e '.[torch]'") from exc
        return lambda out: {k: torch.from_dlpack(v) for k, v in out.items()}
    return lambda out: out


def _to_jax(actions: Any, shape: tuple[int, ...], device: jax.Device) -> jax.Array:
    """Actions as a float32 JAX array on `device`; ValueError if the shape is not `shape`."""
    if type(actions).__module__.startswith("torch"):  # a copy: the step may read it after step() returns
        actions = jax.dlpack.from_dlpack(actions.detach().clone().contiguous())
    if isinstance(actions, jax.Array):
        actions = actions.astype(jnp.float32)
    else:
        actions = np.asarray(actions, np.float32)
    if tuple(actions.shape) != shape:
        raise ValueError(f"actions of shape {tuple(actions.shape)}; expected {shape}")
    return jax.device_put(actions, device)


def _outputs(state: envs_mjx.State, masks: bool) -> dict:
    """What a step hands out, as outputs of the program; `masks`: Gymnasium's `_<key>` info masks too."""
    out = {"obs": state.obs, "reward": state.reward, "cost": state.cost, "terminated": state.done > 0,
           "truncated": state.truncated > 0, **state.metrics}
    if masks:  # every env has every key; one buffer per mask, so that each is the caller's alone
        out.update({f"_{k}": jnp.ones(state.reward.shape, bool) for k in ("cost", *state.metrics)})
    return out


@functools.lru_cache(maxsize=8)
def _make(name: str, nworld: int, episode_length: Optional[int], options: tuple) -> envs_mjx.Env:
    env = envs_mjx.make(name, nworld=nworld, **dict(options))
    if episode_length is not None:
        env.episode_length = episode_length
    return env


@functools.lru_cache(maxsize=8)
def _single_programs(name: str, episode_length: Optional[int], options: tuple) -> tuple:
    """(env, jitted reset, jitted step) of one unbatched env without auto-reset (the `gymnasium.Env`)."""
    env = _make(name, 1, episode_length, options)

    def reset(key):
        state = env.reset(key)
        return state, state.obs

    def step(state, action):
        state = env.step(state, action)
        return state, _outputs(state, masks=False)

    return env, jax.jit(reset), jax.jit(step)


@functools.lru_cache(maxsize=8)
def _vector_reset(name: str, num_envs: int, episode_length: Optional[int], options: tuple) -> tuple:
    """(env, jitted reset) of a batch: one program for every auto-reset mode."""
    env = _make(name, num_envs, episode_length, options)
    vec = VectorEnv(env, num_envs)

    def reset(key):
        states, keys = vec.reset(key)
        return states, keys, states.obs

    return env, jax.jit(reset)


@functools.lru_cache(maxsize=8)
def _vector_programs(name: str, num_envs: int, episode_length: Optional[int], options: tuple, mode: str) -> tuple:
    """(env, jitted reset, step, reset of a mask), shared by every vector env of the same configuration."""
    env, reset = _vector_reset(name, num_envs, episode_length, options)
    vec = VectorEnv(env, num_envs, mode)

    def step(states, reset_keys, actions):
        states, reset_keys = vec.step(states, actions, reset_keys)
        out = _outputs(states, masks=True)
        if mode == vector.SAME_STEP:
            out.update(final_obs=states.info["final_obs"], _final_obs=out["terminated"] | out["truncated"])
        return states, reset_keys, out

    def reset_envs(states, reset_keys, mask):
        states, reset_keys = vec.reset_envs(states, reset_keys, mask)
        return states, reset_keys, states.obs

    return env, reset, jax.jit(step), jax.jit(reset_envs)


def _same(a: Any, b: Any) -> bool:
    try:
        return a is b or bool(a == b)
    except (TypeError, ValueError):  # arrays and the like: only the same object counts
        return False


class _Adapter:
    """What the vector and the single env share: the task, device, output type, spec and renderer."""

    def _setup(self, name: str, device: Device, output: str, cost_in_info: bool, max_episode_steps: Optional[int],
               render_mode: Optional[str], options: dict) -> None:
        self.name = env_name(name)
        self._convert = _converter(output)
        self._check_render_mode(render_mode)
        if max_episode_steps is not None and (not isinstance(max_episode_steps, int) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be an int >= 1 or None, got {max_episode_steps!r}")
        self.device = jax_device(device)
        self.output, self.cost_in_info, self.render_mode = output, cost_in_info, render_mode
        use_compilation_cache()
        self._options = tuple(sorted(options.items()))
        self._state, self._renderer = None, None
        platform = self.device.platform
        kwargs = {"name": self.name, "device": f"{platform}:{jax.devices(platform).index(self.device)}",
                  "output": output, "cost_in_info": cost_in_info, "max_episode_steps": max_episode_steps, **options}
        self.spec = EnvSpec(f"Safety{self.name}-v0", entry_point="envs_mjx.gym:make",
                            vector_entry_point="envs_mjx.gym:make_vec", kwargs=kwargs,
                            max_episode_steps=max_episode_steps or envs_mjx.Env.episode_length)

    def _finish_setup(self, env: envs_mjx.Env) -> None:
        self.env = env
        self.obs_layout = env.obs_layout
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / env.robot.control_dt)}

    @staticmethod
    def _check_render_mode(render_mode: Optional[str]) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: None, 'rgb_array'")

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

    def _step_results(self, out: dict) -> tuple:
        """(obs, reward, cost, terminated, truncated, info), or Gymnasium's five with `cost_in_info`."""
        obs, reward, cost = out.pop("obs"), out.pop("reward"), out.pop("cost")
        terminated, truncated = out.pop("terminated"), out.pop("truncated")
        if self.cost_in_info:  # the vector env's `_cost` mask stays in `out`
            return obs, reward, terminated, truncated, {**out, "cost": cost}
        out.pop("_cost", None)
        return obs, reward, cost, terminated, truncated, out

    def _release(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._state, self._renderer = None, None


class SafetyVectorEnv(_Adapter, gymnasium.vector.VectorEnv):
    """`num_envs` envs of one task stepped by one jitted call; see the module docstring."""

    def __init__(self, name: str, num_envs: int, *, device: Device = None, output: str = "numpy",
                 cost_in_info: bool = False, max_episode_steps: Optional[int] = None,
                 render_mode: Optional[str] = None,
                 autoreset_mode: Union[AutoresetMode, str] = AutoresetMode.SAME_STEP, **options: Any):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.num_envs = num_envs
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self._setup(name, device, output, cost_in_info, max_episode_steps, render_mode, options)
        self.spec.kwargs["autoreset_mode"] = self.autoreset_mode.name.lower()
        env, self._reset_fn, self._step_fn, self._reset_envs_fn = _vector_programs(
            self.name, num_envs, max_episode_steps, self._options, _MODES[self.autoreset_mode])
        self._finish_setup(env)
        self.metadata["autoreset_mode"] = self.autoreset_mode
        self.single_observation_space, self.single_action_space = self._spaces()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> tuple[Any, dict]:
        """Fresh episodes in every env; one int `seed` gives every env its own reproducible layout.

        `options={"reset_mask": mask}` (a bool array of `num_envs`): fresh episodes in those envs only,
        the others go on (for `AutoresetMode.DISABLED`, allowed in every mode); `seed` then
        also reseeds the future resets of every env."""
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed must be one int (it seeds every env) or None, got {seed!r}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"reset takes no options but reset_mask, got {sorted(options)}")
        if mask is not None:
            return self._reset_masked(seed, mask)
        super().reset(seed=None if seed is None else int(seed))
        self._state, self._reset_keys, obs = self._reset_fn(self._key())
        return self._convert({"obs": obs})["obs"], {}

    def _reset_masked(self, seed: Optional[int], mask: Any) -> tuple[Any, dict]:
        if self._state is None or getattr(self, "closed", False):
            raise ResetNeeded(f"{self.name}: reset(options={{'reset_mask': ...}}) needs a full reset() first")
        if type(mask).__module__.startswith("torch"):
            mask = mask.detach().cpu().numpy()
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
            raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},), "
                             f"got {mask.dtype} {mask.shape}")
        if seed is not None:  # new reset keys for every env
            super().reset(seed=int(seed))
            self._reset_keys = jax.random.split(self._key(), self.num_envs)
        self._state, self._reset_keys, obs = self._reset_envs_fn(self._state, self._reset_keys,
                                                                jax.device_put(mask, self.device))
        return self._convert({"obs": obs})["obs"], {}

    def step(self, actions: Any) -> tuple:
        """(obs, reward, cost, terminated, truncated, info), or without cost when `cost_in_info`."""
        self._check_ready()
        acts = _to_jax(actions, (self.num_envs, self.env.action_size), self.device)
        self._state, self._reset_keys, out = self._step_fn(self._state, self._reset_keys, acts)
        return self._step_results(self._convert(out))

    def render(self) -> Optional[tuple[np.ndarray, ...]]:
        """One (240, 320, 3) uint8 frame per env of the current states (render_mode 'rgb_array')."""
        if self.render_mode is None or self._state is None:
            return None
        return tuple(self._frames(self._state, self.num_envs))

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        """Gymnasium's `call`: each env's attribute `name`, or `render`'s frame; `num_envs` values."""
        if name == "render":
            if args or kwargs:
                raise TypeError("render takes no arguments")
            frames = self.render()
            return frames if frames is not None else (None,) * self.num_envs
        value = self._env_attr(name)
        if callable(value):
            raise AttributeError(f"{self!r}: of the envs' methods only 'render' is called through call(); "
                                 f"{name!r} is one of the vector env's own")
        return (value,) * self.num_envs

    def get_attr(self, name: str) -> tuple[Any, ...]:
        """Gymnasium's `get_attr`: the attribute of each env (`observation_space`: one env's), `num_envs` times."""
        return self.call(name)

    def set_attr(self, name: str, values: Union[Sequence[Any], Any]) -> None:
        """Gymnasium's `set_attr`: one value, or one per env, all equal (the envs share one configuration).

        Of the existing attributes only `render_mode` is settable; a new name is set as given."""
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError("Values must be a list or tuple with length equal to the number of environments. "
                             f"Got `{len(values)}` values for {self.num_envs} environments.")
        if not all(_same(v, values[0]) for v in values):
            raise ValueError(f"set_attr({name!r}): the envs share one configuration; give one value for all")
        value = values[0]
        if name == "render_mode":
            self._check_render_mode(value)
        elif name.startswith("_") or hasattr(self, name):
            raise AttributeError(f"set_attr({name!r}): settable attributes are {', '.join(SETTABLE)} and new names")
        setattr(self, name, value)

    def _env_attr(self, name: str) -> Any:
        one_env = {"observation_space": self.single_observation_space, "action_space": self.single_action_space}
        if name in one_env:
            return one_env[name]
        if name.startswith("_") or not hasattr(self, name):
            raise AttributeError(f"the envs of {self!r} have no attribute {name!r}")
        return getattr(self, name)

    def close_extras(self, **kwargs: Any) -> None:
        self._release()

    def __repr__(self) -> str:
        return f"SafetyVectorEnv({self.name}, num_envs={self.num_envs}, output={self.output})"


class SafetyEnv(_Adapter, gymnasium.Env):
    """One env of a task (no auto-reset: call `reset` after an episode ends, as Gymnasium documents)."""

    def __init__(self, name: str, *, device: Device = None, output: str = "numpy", cost_in_info: bool = False,
                 max_episode_steps: Optional[int] = None, render_mode: Optional[str] = None, **options: Any):
        self._setup(name, device, output, cost_in_info, max_episode_steps, render_mode, options)
        env, self._reset_fn, self._step_fn = _single_programs(self.name, max_episode_steps, self._options)
        self._finish_setup(env)
        self.observation_space, self.action_space = self._spaces()

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> tuple[Any, dict]:
        """A fresh episode; the same seed gives the same layout."""
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        super().reset(seed=seed)
        self._state, obs = self._reset_fn(self._key())
        return self._convert({"obs": obs})["obs"], {}

    def step(self, action: Any) -> tuple:
        """(obs, reward, cost, terminated, truncated, info), or without cost when `cost_in_info`;
        reward and cost are floats, the flags bools, info's values floats."""
        self._check_ready()
        self._state, out = self._step_fn(self._state, _to_jax(action, (self.env.action_size,), self.device))
        obs = self._convert({"obs": out.pop("obs")})["obs"]
        out = jax.device_get(out)
        scalars = {k: float(v) for k, v in out.items() if k not in ("terminated", "truncated")}
        return self._step_results({"obs": obs, **scalars, "terminated": bool(out["terminated"]),
                                   "truncated": bool(out["truncated"])})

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
             render_mode: Optional[str] = None, autoreset_mode: Union[AutoresetMode, str] = AutoresetMode.SAME_STEP,
             **options: Any) -> SafetyVectorEnv:
    """`num_envs` envs of task `name` (or its Safety-Gymnasium id) as a `gymnasium.vector.VectorEnv`.

    `impl` and `options` (preset, Physics fields) go to `envs_mjx.make`; `max_episode_steps`
    replaces the 1000-step limit; `autoreset_mode`: Gymnasium's `AutoresetMode` (or its name)."""
    return SafetyVectorEnv(name, num_envs, device=device, output=output, cost_in_info=cost_in_info,
                           max_episode_steps=max_episode_steps, render_mode=render_mode,
                           autoreset_mode=autoreset_mode, impl=impl, **options)


def make(name: str, *, device: Device = None, impl: str = "auto", output: str = "numpy", cost_in_info: bool = False,
         max_episode_steps: Optional[int] = None, render_mode: Optional[str] = None, **options: Any) -> SafetyEnv:
    """One env of task `name` (or its Safety-Gymnasium id) as a `gymnasium.Env`; arguments as `make_vec`'s."""
    return SafetyEnv(name, device=device, output=output, cost_in_info=cost_in_info,
                     max_episode_steps=max_episode_steps, render_mode=render_mode, impl=impl, **options)


def __getattr__(name: str) -> Any:
    """`SB3VecEnv`, imported on first use: stable-baselines3 is an optional extra."""
    if name == "SB3VecEnv":
        try:
            from envs_mjx.sb3 import SB3VecEnv
        except ModuleNotFoundError as exc:
            if (exc.name or "").split(".")[0] != "stable_baselines3":
                raise
            raise ImportError("envs_mjx.gym.SB3VecEnv needs stable-baselines3: pip install -e '.[sb3]'") from exc
        return SB3VecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
