"""SAC, TD3 and OPAC² each learn the toy point-goal task to near-optimal return on a CPU budget.

The yardstick is the scripted full-speed policy (optimal within β, see opac2_jax/testing/toy_env.py); a
policy that does not move scores about −70, the scripted one about −10.4.
"""


import jax
import pytest

from opac2_jax.algos import opac2, sac, td3
from opac2_jax.testing import rollouts
from opac2_jax.testing.toy_env import TOY_BETA, ToyPointGoal, toy_hparams

BETA = TOY_BETA
TOLERANCE = 1.5  # return units; ~2% of the gap between standing still and the optimum
# toy_hparams: a faster lr and shorter horizon than the paper's, so that 3,200 updates (3,400 env
# steps) suffice.


@pytest.mark.parametrize("algo", [opac2, sac, td3], ids=["opac2", "sac", "td3"])
def test_reaches_near_optimal_return(algo):
    env = ToyPointGoal()
    train = rollouts.make_train(algo, env, algo.Config(hidden=(64, 64)), num_envs=4, random_iterations=50,
                                iterations=800, batch_size=128)
    key = jax.random.PRNGKey(123)
    scripted = rollouts.episode_returns(env, lambda o, k: env.scripted_action(o), key, BETA)
    still = rollouts.episode_returns(env, lambda o, k: 0.0 * o[..., :1], key, BETA)
    assert float(still["reward"]) < float(scripted["reward"]) - 30.0  # the task is not trivial
    for seed in (0, 2):  # two seeds, compiled once; 5 seeds all passed with margin when this was written
        ts, metrics = train(jax.random.PRNGKey(seed), toy_hparams(algo))
        assert float(metrics["nonfinite_frac"].max()) == 0.0
        learned = rollouts.episode_returns(env, lambda o, k: algo.act(ts, o, k, True), key, BETA)
        assert float(learned["reward"]) >= float(scripted["reward"]) - TOLERANCE, (seed, learned, scripted)
