"""SAC, TD3 and OPAC² each learn the toy point-goal task to near-optimal return on a CPU budget.

The yardstick is the scripted full-speed policy (optimal within β, see opac2_jax/toy_env.py); a
policy that does not move scores about −70, the scripted one about −10.4.
"""

import math

import jax
import pytest

from opac2_jax.algos import _testing, opac2, sac, td3
from opac2_jax.toy_env import ToyPointGoal

BETA = 0.1
TOLERANCE = 1.5  # return units; ~2% of the gap between standing still and the optimum


def hparams(algo):
    # A faster lr and shorter horizon than the paper's (1e-4, 0.99), so that 3,200 updates (3,400 env
    # steps) suffice; α starts at 0.1 because with α = 1 the entropy term dominates these ~1-per-step
    # rewards for too long.
    base = dict(lr=1e-3, beta=BETA, gamma=0.95)
    if algo is not td3:
        base["init_log_alpha"] = math.log(0.1)
    return algo.HParams(**base)


@pytest.mark.parametrize("algo", [opac2, sac, td3], ids=["opac2", "sac", "td3"])
def test_reaches_near_optimal_return(algo):
    env = ToyPointGoal()
    train = _testing.make_train(algo, env, algo.Config(hidden=(64, 64)), num_envs=4, random_iterations=50,
                                iterations=800, batch_size=128)
    key = jax.random.PRNGKey(123)
    scripted = _testing.episode_returns(env, lambda o, k: env.scripted_action(o), key, BETA)
    still = _testing.episode_returns(env, lambda o, k: 0.0 * o[..., :1], key, BETA)
    assert float(still["reward"]) < float(scripted["reward"]) - 30.0  # the task is not trivial
    for seed in (0, 2):  # two seeds, compiled once; 5 seeds all passed with margin when this was written
        ts, metrics = train(jax.random.PRNGKey(seed), hparams(algo))
        assert float(metrics["nonfinite_frac"].max()) == 0.0
        learned = _testing.episode_returns(env, lambda o, k: algo.act(ts, o, k, True), key, BETA)
        assert float(learned["reward"]) >= float(scripted["reward"]) - TOLERANCE, (seed, learned, scripted)
