"""stable-baselines3's `VecEnv` over `envs_mjx.gym`'s vector env (the `sb3` extra).

    from stable_baselines3 import PPO
    from envs_mjx.gym import SB3VecEnv, make_vec
    PPO("MlpPolicy", SB3VecEnv(make_vec("PointGoal2", 64, cost_in_info=True))).learn(100_000)

SB3's conventions, as its `DummyVecEnv` keeps them: `step` returns (obs, reward, done, infos) with
`done` = terminated or truncated, one info dict per env holding `cost`, each raw cost term,
`goal_met`, `physics_overflow`, `cost_exception`, `TimeLimit.truncated` (a time limit that is not
a termination) and,
where an episode ended, `terminal_observation` (its real last observation; `obs` is already the
next episode's first). The vector env must use NumPy output and the `SAME_STEP` auto-reset (both
`make_vec`'s defaults); its six-value and its five-value step are both read. `seed(s)` followed by
`reset()` seeds every env from `s` (each env gets its own layout).
"""

from __future__ import annotations

import warnings
from typing import Any, Optional, Sequence

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn


class SB3VecEnv(VecEnv):
    """A stable-baselines3 `VecEnv` of the `num_envs` envs of an `envs_mjx.gym.SafetyVectorEnv`."""

    def __init__(self, envs: Any):
        if getattr(envs, "output", None) != "numpy":
            raise ValueError(f"SB3VecEnv needs NumPy output (make_vec(..., output='numpy')), got "
                             f"{getattr(envs, 'output', None)!r}")
        if getattr(envs, "autoreset_mode", None) != AutoresetMode.SAME_STEP:
            raise ValueError("SB3VecEnv needs AutoresetMode.SAME_STEP (make_vec's default), got "
                             f"{getattr(envs, 'autoreset_mode', None)}")
        self.envs = envs
        self._actions: Optional[np.ndarray] = None
        super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)

    def reset(self) -> np.ndarray:
        if any(self._options):
            raise ValueError(f"SB3VecEnv: reset takes no options, got {self._options[0]}")
        seed = self._seeds[0]
        obs, _ = self.envs.reset(seed=seed)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        out = self.envs.step(self._actions)
        if len(out) == 6:
            obs, reward, cost, terminated, truncated, info = out
        else:
            obs, reward, terminated, truncated, info = out
            cost = info["cost"]
        done = terminated | truncated
        columns = {"cost": cost, **{k: v for k, v in info.items() if not k.startswith("_") and k not in
                                    ("cost", "final_obs")}}
        rows = zip(*(column.tolist() for column in columns.values()))
        infos = [dict(zip(columns, row), **{"TimeLimit.truncated": limit})
                 for row, limit in zip(rows, (truncated & ~terminated).tolist())]
        for i in np.flatnonzero(done):
            infos[i]["terminal_observation"] = info["final_obs"][i]
        return obs, reward, done, infos

    def close(self) -> None:
        self.envs.close()

    def get_images(self) -> Sequence[Optional[np.ndarray]]:
        if self.render_mode != "rgb_array":
            warnings.warn(f"The render mode is {self.render_mode}, but this method assumes it is `rgb_array` "
                          "to obtain images.")
            return [None] * self.num_envs
        return list(self.envs.render())

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        values = self.envs.get_attr(attr_name)
        return [values[i] for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
            raise ValueError(f"set_attr({attr_name!r}): the envs share one configuration; set it for all of them")
        self.envs.set_attr(attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        values = self.envs.call(method_name, *method_args, **method_kwargs)
        return [values[i] for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]  # the envs are not separate gymnasium.Env objects
