"""PointGoal2 with short episodes, for the stability-study tests that compile the same random-action programs."""

import jax

import envs_mjx


def short_env(steps: int):
    """PointGoal2 whose episodes end after `steps` steps, with JAX's in-process caches cleared first.

    A process that traced the same MJX functions before (the env tests of its worker, an earlier
    test) lowers them with extra copies of shared sub-functions: the same program under another
    compilation-cache key. Lowered as in a fresh process, each test's programs load from the cache
    what the previous test of the same sizes compiled."""
    jax.clear_caches()
    env = envs_mjx.make("PointGoal2")
    env.episode_length = steps
    return env
