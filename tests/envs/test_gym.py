"""envs_mjx.gym on PointGoal2: Gymnasium's checker, the vector env's step and auto-reset (both modes that
auto-reset, under Gymnasium's own wrappers), its Gymnasium surface (call, get_attr, set_attr, spec),
seeding, the output types and who owns them, agreement with envs_mjx.make, and a PyTorch training
loop on the torch output. The libraries people train with: test_gym_libraries.py.

Compiling is the cost. Every vector test uses one configuration (8 envs, 5-step episodes), whose
programs envs_mjx.gym compiles once per process and shares between env objects; the agreement test
steps the env tests' shared batch-8 programs (tests/envs/_helpers.py), so the file runs in the
PointGoal2 group beside them.
"""

import copy
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs the gym extra: pip install -e '.[gym]'")

from gymnasium.error import ResetNeeded  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from gymnasium.wrappers.vector import NormalizeObservation, RecordEpisodeStatistics  # noqa: E402

from envs_mjx import gym  # noqa: E402
from tests.envs._helpers import programs  # noqa: E402

pytestmark = pytest.mark.mjx_env("PointGoal2")

N, LIMIT = 8, 5  # the _helpers batch; a short time limit, so episodes end within the tests
TERMS = ("cost_hazards", "cost_vases_contact", "cost_vases_velocity")


def vector(**kwargs) -> gym.SafetyVectorEnv:
    return gym.make_vec("PointGoal2", N, max_episode_steps=LIMIT, **kwargs)


@pytest.fixture(scope="module")
def vec():
    env = vector()
    yield env
    env.close()


def actions(seed: int, steps: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (steps, N, 2)).astype(np.float32)


@pytest.mark.parametrize("kwargs, message", [
    (dict(name="PointGoal3", num_envs=2), "valid names: PointGoal2, .*SafetyPointGoal2-v0"),
    (dict(name="PointGoal2", num_envs=0), "num_envs must be an int >= 1"),
    (dict(name="PointGoal2", num_envs=2, output="pandas"), "valid outputs: numpy, torch, jax"),
    (dict(name="PointGoal2", num_envs=2, render_mode="human"), "valid: None, 'rgb_array'"),
    (dict(name="PointGoal2", num_envs=2, max_episode_steps=0), "max_episode_steps must be an int >= 1"),
    (dict(name="PointGoal2", num_envs=2, device="tpu:7"), "none such here"),
    (dict(name="PointGoal2", num_envs=2, autoreset_mode="sometimes"), "valid: AutoresetMode.SAME_STEP, NEXT_STEP"),
])
def test_bad_arguments_name_the_valid_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make_vec(**kwargs)


def test_safety_gymnasium_ids_are_aliases():
    assert gym.env_name("SafetyDoggoPush2-v0") == "DoggoPush2" and gym.env_name("CarButton2") == "CarButton2"
    assert len(gym.SAFETY_GYMNASIUM_IDS) == 9


def test_spaces_and_the_six_values(vec):
    assert vec.autoreset_mode == vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert vec.single_observation_space.shape == (60,) and vec.single_observation_space.dtype == np.float32
    assert vec.observation_space.shape == (N, 60) and vec.action_space.shape == (N, 2)
    assert np.all(vec.action_space.low == -1) and np.all(vec.action_space.high == 1)
    obs, info = vec.reset(seed=0)
    assert obs in vec.observation_space and info == {}
    out = vec.step(vec.action_space.sample())
    assert len(out) == 6
    obs, reward, cost, terminated, truncated, info = out
    assert obs.shape == (N, 60) and obs.dtype == np.float32 and obs in vec.observation_space
    assert reward.shape == cost.shape == (N,) and reward.dtype == cost.dtype == np.float32
    assert terminated.dtype == truncated.dtype == np.bool_ and terminated.shape == (N,)
    assert set(np.unique(cost)) <= {0.0, 1.0}
    np.testing.assert_array_equal(cost, (sum(info[t] for t in TERMS) > 0).astype(np.float32))
    for key in (*TERMS, "goal_met", "physics_overflow", "cost_exception", "final_obs"):
        assert info[key].shape[0] == N and info[f"_{key}"].dtype == np.bool_, key
    assert "cost" not in info


def test_wrong_action_shape_and_step_before_reset(vec):
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(8, 3\); expected \(8, 2\)"):
        vec.step(np.zeros((N, 3)))
    with pytest.raises(ResetNeeded):
        vector().step(np.zeros((N, 2)))  # a new object of the same configuration: no new compile


def test_same_step_autoreset_starts_a_fresh_layout(vec):
    obs, _ = vec.reset(seed=1)
    hazards = np.asarray(vec.state.info["hazards"])
    acts = actions(1, LIMIT + 1)
    for t in range(LIMIT - 1):
        _, _, _, terminated, truncated, info = vec.step(acts[t])
        assert not truncated.any() and not info["_final_obs"].any()
    obs, _, _, terminated, truncated, info = vec.step(acts[LIMIT - 1])
    assert truncated.all() and not terminated.any() and info["_final_obs"].all()
    assert np.abs(info["final_obs"] - obs).max(axis=1).min() > 0  # the real last obs, not the new first one
    np.testing.assert_array_equal(np.asarray(vec.state.info["steps"]), 0)
    assert (np.abs(np.asarray(vec.state.info["hazards"]) - hazards).max(axis=(1, 2)) > 0).all()
    obs, _, _, _, truncated, info = vec.step(acts[LIMIT])
    assert not truncated.any() and not info["_final_obs"].any()
    np.testing.assert_array_equal(info["final_obs"], obs)


def test_next_step_autoreset_under_gymnasiums_wrappers(vec):
    """NEXT_STEP, Gymnasium's own default: NormalizeObservation(RecordEpisodeStatistics(...)) runs on it.

    The ended episode's last observation comes one step later than SAME_STEP's reset, and that step
    restarts from the layout SAME_STEP draws (the same per-env reset keys)."""
    raw = vector(autoreset_mode=AutoresetMode.NEXT_STEP, cost_in_info=True)
    assert raw.autoreset_mode == raw.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    envs = NormalizeObservation(RecordEpisodeStatistics(raw))
    acts = actions(7, LIMIT + 1)
    vec.reset(seed=7)
    same = [vec.step(a) for a in acts]
    envs.reset(seed=7)
    nxt, raw_obs = [], []
    for a in [*acts[:LIMIT], np.full((N, 2), 0.5, np.float32), acts[LIMIT]]:  # the reset step's action is ignored
        nxt.append(envs.step(a))
        raw_obs.append(np.asarray(raw.state.obs))
    for t in range(LIMIT - 1):  # two programs: equal up to XLA's float rounding
        np.testing.assert_allclose(raw_obs[t], same[t][0], atol=1e-5)
        np.testing.assert_allclose(nxt[t][1], same[t][1], atol=1e-6)  # rewards
        np.testing.assert_array_equal(nxt[t][4]["cost"], same[t][2])
    _, reward, terminated, truncated, info = nxt[LIMIT - 1]
    assert truncated.all() and not terminated.any() and "final_obs" not in info
    np.testing.assert_allclose(raw_obs[LIMIT - 1], same[LIMIT - 1][5]["final_obs"], atol=1e-5)  # the ended episode's last
    np.testing.assert_array_equal(info["episode"]["l"], LIMIT)
    np.testing.assert_allclose(info["episode"]["r"], sum(out[1] for out in same[:LIMIT]), rtol=1e-5)
    _, reward, terminated, truncated, info = nxt[LIMIT]  # the reset step
    assert not (reward.any() or info["cost"].any() or terminated.any() or truncated.any())
    np.testing.assert_allclose(raw_obs[LIMIT], same[LIMIT - 1][0], atol=1e-5)  # the new episode's first observation
    np.testing.assert_allclose(raw_obs[LIMIT + 1], same[LIMIT][0], atol=1e-5)
    assert envs.obs_rms.count > LIMIT and not np.allclose(nxt[-1][0], raw_obs[-1])  # normalized
    # SAME_STEP: RecordEpisodeStatistics counts the same episode; the observation wrappers refuse the mode
    stats = RecordEpisodeStatistics(vector(cost_in_info=True))
    stats.reset(seed=7)
    info = [stats.step(a) for a in acts[:LIMIT]][-1][4]
    np.testing.assert_array_equal(info["episode"]["l"], LIMIT)
    with pytest.raises(ValueError, match="NEXT_STEP"):
        NormalizeObservation(vector(cost_in_info=True))


def test_seeds_reproduce_layouts_and_resets(vec):
    def episode_starts(seed):
        first, _ = vec.reset(seed=seed)
        for a in actions(2, LIMIT):
            nxt = vec.step(a)[0]
        return first, nxt, vec.reset()[0]

    a, b, c = episode_starts(7), episode_starts(7), episode_starts(8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    assert len({row.tobytes() for row in a[0]}) == N  # every env its own layout
    with pytest.raises(ValueError, match="seed must be one int"):
        vec.reset(seed=[1, 2])


def test_rewards_and_costs_agree_with_envs_mjx_make(vec):
    p = programs("PointGoal2")
    vec.reset(seed=3)
    ref = vec.state.replace(info={k: v for k, v in vec.state.info.items() if k != "final_obs"})
    acts = actions(3, LIMIT)
    for t, a in enumerate(acts):
        obs, reward, cost, _, _, info = vec.step(a)
        ref = p.step(ref, a)
        np.testing.assert_allclose(reward, ref.reward, atol=1e-6)
        np.testing.assert_array_equal(cost, ref.cost)
        for key in (*TERMS, "goal_met"):
            np.testing.assert_array_equal(info[key], ref.metrics[key])
        np.testing.assert_allclose(info["final_obs"], ref.obs, atol=1e-5)
        if t < LIMIT - 1:
            np.testing.assert_allclose(obs, ref.obs, atol=1e-5)


def test_cost_in_info_gives_gymnasiums_five_values(vec):
    five = vector(cost_in_info=True)
    five.reset(seed=4)
    vec.reset(seed=4)
    a = actions(4, 1)[0]
    out5, out6 = five.step(a), vec.step(a)
    assert len(out5) == 5
    np.testing.assert_array_equal(out5[-1]["cost"], out6[2])
    assert out5[-1]["_cost"].all()
    np.testing.assert_array_equal(out5[1], out6[1])


def test_outputs_belong_to_the_caller(vec):
    """Writable NumPy arrays, each its own: editing them in place changes neither the env's state nor
    its later steps (Safety-Gymnasium's vector env hands out arrays that are the caller's too)."""
    acts = actions(8, LIMIT + 1)

    def run(edit: bool) -> list:
        obs, _ = vec.reset(seed=8)
        seen = [obs.copy()]
        if edit:
            obs -= obs.mean(0)
        for a in acts:
            out = vec.step(a)
            seen.append(copy.deepcopy(out))
            if edit:
                state_obs = np.asarray(vec.state.obs).copy()
                arrays = [*out[:5], *out[5].values()]
                assert all(x.flags.writeable and x.flags.owndata for x in arrays)
                assert len({id(x) for x in arrays}) == len(arrays)  # no two outputs share an array
                for x in arrays:
                    x[...] = np.ones_like(x)
                np.testing.assert_array_equal(np.asarray(vec.state.obs), state_obs)
        return seen

    clean, edited = run(False), run(True)
    for a, b in zip(jax.tree.leaves(clean), jax.tree.leaves(edited)):
        np.testing.assert_array_equal(a, b)


def test_torch_outputs_share_no_memory_with_the_state(vec):
    torch = pytest.importorskip("torch", reason="needs the torch extra: pip install -e '.[torch]'")
    env = vector(output="torch")
    obs, _ = env.reset(seed=9)
    obs.mul_(0)
    assert np.abs(np.asarray(env.state.obs)).max() > 0
    first = env.step(torch.zeros((N, 2)))
    state = jax.device_get(env.state)
    for x in [*first[:5], *first[5].values()]:
        x.zero_()
    np.testing.assert_array_equal(np.asarray(env.state.obs), state.obs)
    np.testing.assert_array_equal(np.asarray(env.state.reward), state.reward)
    vec.reset(seed=9)
    ref = [vec.step(np.zeros((N, 2), np.float32)) for _ in range(2)][1]
    np.testing.assert_array_equal(env.step(torch.zeros((N, 2)))[0].numpy(), ref[0])


def _as_numpy(x):
    return x.numpy() if hasattr(x, "numpy") else np.asarray(x)


@pytest.mark.parametrize("output", ["numpy", "torch"])
def test_a_refused_step_ends_the_episode(vec, output):
    """A NaN action in envs 0 and 1 (one component of env 1's) ends their episodes as Safety Gym's
    exception branch does; the fresh episodes after it and the other envs step on, all finite."""
    zeros = np.zeros((N, 2), np.float32)
    acts = zeros.copy()
    acts[0], acts[1, 0] = np.nan, np.nan
    if output == "torch":
        torch = pytest.importorskip("torch", reason="needs the torch extra: pip install -e '.[torch]'")
        env, acts, zeros = vector(output="torch"), torch.from_numpy(acts), torch.from_numpy(zeros)
    else:
        env = vec
    env.reset(seed=4)
    obs, reward, cost, terminated, truncated, info = env.step(acts)
    obs, reward, cost, terminated, truncated = (_as_numpy(x) for x in (obs, reward, cost, terminated, truncated))
    refused = np.arange(N) < 2
    np.testing.assert_array_equal(terminated, refused)
    np.testing.assert_array_equal(_as_numpy(info["cost_exception"]), refused.astype(np.float32))
    np.testing.assert_array_equal(reward[refused], -10.0)
    assert not cost[refused].any() and not truncated.any()
    assert np.isfinite(obs).all() and np.isfinite(_as_numpy(info["final_obs"])).all()
    np.testing.assert_array_equal(np.asarray(env.state.info["steps"]), np.where(refused, 0, 1))  # fresh episodes
    obs, _, _, terminated, _, info = env.step(zeros)
    assert np.isfinite(_as_numpy(obs)).all() and not _as_numpy(terminated).any()
    assert not _as_numpy(info["cost_exception"]).any()


def test_the_gymnasium_vector_env_surface():
    """call / get_attr / set_attr as Gymnasium's vector envs have them, a spec, an idempotent close."""
    env = vector()
    assert env.get_attr("render_mode") == (None,) * N and env.call("render") == (None,) * N
    assert env.get_attr("observation_space") == (env.single_observation_space,) * N
    assert env.call("obs_layout")[0] == env.obs_layout
    env.set_attr("render_mode", "rgb_array")
    assert env.render_mode == "rgb_array" and env.get_attr("render_mode") == ("rgb_array",) * N
    env.set_attr("render_mode", [None] * N)
    env.set_attr("tag", "mine")
    assert env.get_attr("tag") == ("mine",) * N
    with pytest.raises(ValueError, match="valid: None, 'rgb_array'"):
        env.set_attr("render_mode", "human")
    with pytest.raises(ValueError, match="one value for all"):
        env.set_attr("render_mode", ["rgb_array"] + [None] * (N - 1))
    with pytest.raises(ValueError, match="length equal to the number of environments"):
        env.set_attr("render_mode", [None])
    with pytest.raises(AttributeError, match="settable attributes are render_mode"):
        env.set_attr("num_envs", 3)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        env.get_attr("nothing")
    with pytest.raises(AttributeError, match="only 'render'"):
        env.call("step", np.zeros((N, 2)))
    spec = env.spec
    assert spec.id == "SafetyPointGoal2-v0" and spec.max_episode_steps == LIMIT
    assert spec.vector_entry_point == "envs_mjx.gym:make_vec" and spec.entry_point == "envs_mjx.gym:make"
    assert spec.kwargs["name"] == "PointGoal2" and spec.kwargs["autoreset_mode"] == "same_step"
    assert "SafetyPointGoal2-v0" in spec.to_json()
    env.close()
    env.close()
    assert env.closed


def test_jax_output_stays_on_the_device():
    env = vector(output="jax")
    obs, _ = env.reset(seed=0)
    out = env.step(jax.numpy.zeros((N, 2)))
    assert all(isinstance(x, jax.Array) for x in (obs, *out[:5], *out[5].values()))
    assert out[0].devices() == {env.device}
    env.close()
    assert env.closed
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros((N, 2)))


# Lidar and velocity readings have no bound, as in Safety Gym: the checker's hint about infinite
# Box limits is expected; any other warning of the checker fails the test.
@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value is:UserWarning")
@pytest.mark.filterwarnings("error::UserWarning")
def test_gymnasium_env_checker_passes_the_single_env():
    env = gym.make("SafetyPointGoal2-v0", cost_in_info=True)
    check_env(env, skip_render_check=True)
    six = gym.make("PointGoal2")  # same programs; cost returned, not in info
    six.reset(seed=0)
    obs, reward, cost, terminated, truncated, info = six.step(np.zeros(2, np.float32))
    assert obs.shape == (60,) and isinstance(reward, float) and cost in (0.0, 1.0)
    assert terminated is False and truncated is False and set(TERMS) <= set(info) and "cost" not in info
    with pytest.raises(ValueError, match=r"expected \(2,\)"):
        six.step(np.zeros(3))


def test_render_gives_rgb_frames():
    from opac2_jax.report.render import gl_backend

    backend = gl_backend()
    if backend is None:
        pytest.skip("no offscreen OpenGL backend (EGL or OSMesa)")
    code = textwrap.dedent(f"""
        import numpy as np
        from envs_mjx import gym
        env = gym.make("PointGoal2", render_mode="rgb_array")
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8, (frame.shape, frame.dtype)
        assert frame.std() > 5, frame.std()
        vec = gym.make_vec("PointGoal2", {N}, max_episode_steps={LIMIT}, render_mode="rgb_array")
        vec.reset(seed=0)
        frames = vec.render()
        assert len(frames) == {N} and not np.array_equal(frames[0], frames[1])
        vec.close(); env.close()
        print("ok")
    """)
    res = subprocess.run([sys.executable, "-c", code], env={**os.environ, "MUJOCO_GL": backend},
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-3000:]


def test_a_pytorch_actor_critic_trains_on_the_torch_output():
    torch = pytest.importorskip("torch", reason="needs the torch extra: pip install -e '.[torch]'")
    torch.manual_seed(0)
    env = vector(output="torch")
    obs, _ = env.reset(seed=5)
    assert isinstance(obs, torch.Tensor) and obs.dtype == torch.float32 and obs.shape == (N, 60)
    actor = torch.nn.Sequential(torch.nn.Linear(60, 32), torch.nn.Tanh(), torch.nn.Linear(32, 2))
    critic = torch.nn.Sequential(torch.nn.Linear(60, 32), torch.nn.Tanh(), torch.nn.Linear(32, 1))
    log_std = torch.nn.Parameter(torch.full((2,), -0.5))
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters(), log_std], lr=3e-3)
    before = [p.detach().clone() for p in actor.parameters()]
    value_losses, costs = [], []
    for _ in range(40):  # 320 agent steps of one-step actor-critic on r - 0.1 c
        dist = torch.distributions.Normal(actor(obs), log_std.exp())
        action = dist.sample().clamp(-1, 1)
        nxt, reward, cost, terminated, truncated, info = env.step(action)
        assert isinstance(reward, torch.Tensor) and terminated.dtype == torch.bool
        boot = torch.where(truncated[:, None], info["final_obs"], nxt)  # bootstrap from the real last obs
        with torch.no_grad():
            target = reward - 0.1 * cost + 0.99 * (~terminated) * critic(boot).squeeze(-1)
        value = critic(obs).squeeze(-1)
        advantage = (target - value).detach()
        value_loss = (target - value).pow(2).mean()
        actor_loss = -(dist.log_prob(action).sum(-1) * advantage).mean()
        opt.zero_grad()
        (value_loss + actor_loss).backward()
        opt.step()
        value_losses.append(value_loss.item())
        costs.append(cost.sum().item())
        obs = nxt
    assert all(np.isfinite(value_losses))
    assert np.mean(value_losses[-10:]) < 0.5 * np.mean(value_losses[:5])
    assert any(not torch.equal(a, b) for a, b in zip(before, actor.parameters()))
