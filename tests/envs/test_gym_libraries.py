"""envs_mjx.gym with the libraries people train with, unmodified: torchrl's GymWrapper and
check_env_specs (SAME_STEP and DISABLED auto-reset), skrl's PPO with its default SequentialTrainer,
stable-baselines3's PPO through SB3VecEnv. Each is skipped where its library is not installed (CI has
none of them, nor torch); the import and compilation-cache checks run everywhere.

Small on purpose: test_gym.py's configuration (8 envs, 5-step episodes), whose programs the
process has compiled already, and a few hundred agent steps each.
"""

import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs the gym extra: pip install -e '.[gym]'")

from gymnasium.vector import AutoresetMode  # noqa: E402

from envs_mjx import gym  # noqa: E402
from tests.envs.test_gym import LIMIT, N, vector  # noqa: E402

pointgoal2 = pytest.mark.mjx_env("PointGoal2")  # the PointGoal2 programs' worker, beside test_gym.py


def _skip_without(*modules: str) -> None:
    for module in modules:
        pytest.importorskip(module, reason=f"{module} is not installed (pip install {module.replace('_', '-')})")


def _parameters(module) -> list:
    return [p.detach().clone() for p in module.parameters()]


@pointgoal2
@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_torchrl_gym_wrapper_passes_check_env_specs(mode):
    _skip_without("torch", "torchrl")
    import torch
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    env = GymWrapper(vector(cost_in_info=True, autoreset_mode=mode))
    assert env.batch_size == torch.Size([N])
    check_env_specs(env, seed=0)
    td = env.rollout(LIMIT + 2, break_when_any_done=False)
    assert td["next", "truncated"][:, LIMIT - 1].all() and not td["next", "done"][:, :LIMIT - 1].any()
    # the ending step's next observation is the episode's last; the next root one a fresh episode's first
    assert (td["next", "observation"][:, LIMIT - 1] - td["observation"][:, LIMIT]).abs().amax(-1).min() > 0
    assert torch.isfinite(td["next", "observation"]).all()
    env.close()


@pointgoal2
def test_skrl_ppo_trains_with_its_default_trainer(tmp_path):
    _skip_without("torch", "skrl")
    import torch
    from skrl.agents.torch.ppo import PPO, PPO_CFG
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.memories.torch import RandomMemory
    from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
    from skrl.trainers.torch import SequentialTrainer

    class Policy(GaussianMixin, Model):
        def __init__(self, observation_space, action_space, device):
            Model.__init__(self, observation_space=observation_space, action_space=action_space, device=device)
            GaussianMixin.__init__(self, clip_actions=True)
            self.net = torch.nn.Sequential(torch.nn.Linear(self.num_observations, 32), torch.nn.Tanh(),
                                           torch.nn.Linear(32, self.num_actions))
            self.log_std = torch.nn.Parameter(torch.zeros(self.num_actions))

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {"log_std": self.log_std}

    class Value(DeterministicMixin, Model):
        def __init__(self, observation_space, action_space, device):
            Model.__init__(self, observation_space=observation_space, action_space=action_space, device=device)
            DeterministicMixin.__init__(self)
            self.net = torch.nn.Sequential(torch.nn.Linear(self.num_observations, 32), torch.nn.Tanh(),
                                           torch.nn.Linear(32, 1))

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {}

    torch.manual_seed(0)
    env = wrap_env(vector(cost_in_info=True))  # NumPy output: skrl's Gymnasium wrapper makes the tensors
    spaces = dict(observation_space=env.observation_space, action_space=env.action_space, device=env.device)
    models = {"policy": Policy(**spaces), "value": Value(**spaces)}
    cfg = PPO_CFG(rollouts=8, learning_epochs=2, mini_batches=2)
    cfg.experiment.directory = str(tmp_path)
    agent = PPO(models=models, memory=RandomMemory(memory_size=8, num_envs=env.num_envs, device=env.device),
                cfg=cfg, **spaces)
    before = _parameters(models["policy"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        SequentialTrainer(env=env, agents=agent, cfg={"timesteps": 24, "disable_progressbar": True,
                                                      "close_environment_at_exit": False}).train()
    env.close()
    assert not [w for w in caught if "sourceTensor" in str(w.message)]  # NumPy in, no tensor-copy warning
    assert any(not torch.equal(a, b) for a, b in zip(before, models["policy"].parameters()))


@pointgoal2
def test_sb3_ppo_trains_through_sb3_vec_env():
    _skip_without("torch", "stable_baselines3")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv, VecMonitor

    envs = gym.SB3VecEnv(vector(cost_in_info=True))
    assert isinstance(envs, VecEnv) and envs.num_envs == N
    envs.seed(3)
    envs.reset()
    for _ in range(LIMIT):  # SB3's conventions on the step that hits the time limit
        obs, reward, done, infos = envs.step(np.zeros((N, 2), np.float32))
    assert obs.shape == (N, 60) and reward.dtype == np.float32 and done.all()
    assert all(info["TimeLimit.truncated"] is True for info in infos)
    assert {"cost", "cost_hazards", "goal_met", "physics_overflow", "terminal_observation"} <= set(infos[0])
    assert infos[0]["terminal_observation"].shape == (60,)
    assert not np.array_equal(infos[0]["terminal_observation"], obs[0])
    obs, _, done, infos = envs.step(np.zeros((N, 2), np.float32))
    assert not done.any() and "terminal_observation" not in infos[0] and infos[0]["TimeLimit.truncated"] is False
    assert envs.get_attr("render_mode") == [None] * N and envs.env_method("render", indices=[0, 1]) == [None] * 2
    assert envs.env_is_wrapped(VecEnv) == [False] * N
    with pytest.raises(ValueError, match="share one configuration"):
        envs.set_attr("render_mode", None, indices=[0])

    model = PPO("MlpPolicy", VecMonitor(envs), n_steps=32, batch_size=64, n_epochs=2, device="cpu", seed=0)
    before = _parameters(model.policy)
    model.learn(total_timesteps=512)  # two rollouts of 32 steps x 8 envs
    assert model.num_timesteps == 512
    assert all(ep["l"] == LIMIT for ep in model.ep_info_buffer) and len(model.ep_info_buffer) >= N
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    for bad in (dict(output="jax"), dict(autoreset_mode=AutoresetMode.NEXT_STEP)):
        with pytest.raises(ValueError, match="SB3VecEnv needs"):
            gym.SB3VecEnv(vector(**bad))


def _python(code: str, **env: str) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items()
               if not k.startswith("JAX_COMPILATION_CACHE") and k != "OPAC2_JAX_CACHE_DIR"}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env={**environ, **env},
                          capture_output=True, text=True, timeout=300)


def test_envs_mjx_gym_imports_without_the_optional_libraries():
    res = _python("""
        import sys
        for name in ("torch", "stable_baselines3", "skrl", "torchrl"):
            sys.modules[name] = None  # as if not installed
        import envs_mjx.gym
        try:
            envs_mjx.gym.SB3VecEnv
        except ImportError as exc:
            assert "pip install -e '.[sb3]'" in str(exc), exc
        else:
            raise AssertionError("SB3VecEnv without stable-baselines3")
        print("ok")
    """)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-3000:]


def test_making_an_env_turns_on_train_pys_compilation_cache_unless_the_user_chose(tmp_path):
    res = _python(f"""
        import os
        import jax
        from envs_mjx import gym
        from opac2_jax.training import compile_cache

        def unset():
            jax.config.update("jax_compilation_cache_dir", None)
            jax.config.update("jax_enable_compilation_cache", True)

        assert jax.config.jax_compilation_cache_dir is None
        env = gym.make_vec("PointGoal2", 2)  # builds the model; compiles nothing yet
        assert jax.config.jax_compilation_cache_dir == str(compile_cache.default_dir())  # train.py's folder
        print(jax.config.jax_compilation_cache_dir)
        jax.config.update("jax_compilation_cache_dir", "/elsewhere")
        assert gym.use_compilation_cache() == "/elsewhere"  # the process's own choice stays
        unset()
        jax.config.update("jax_enable_compilation_cache", False)
        assert gym.use_compilation_cache() is None and jax.config.jax_compilation_cache_dir is None
        unset()
        assert gym.use_compilation_cache({str(tmp_path / "mine")!r}) == {str(tmp_path / "mine")!r}
        unset()
        os.environ["OPAC2_JAX_CACHE_DIR"] = "off"  # train.py's switch turns it off here too
        assert gym.use_compilation_cache() is None
    """, XDG_CACHE_HOME=str(tmp_path))
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip().splitlines()[-1] == str(tmp_path / "opac2-jax" / "xla")
