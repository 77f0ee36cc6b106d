"""--matmul-precision: its names, what each one puts into the networks' matmuls (and only there), and
the refusal of tf32 and bf16 where the backend would not run them as named (the CPU)."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import train
from opac2_jax.algos import ALGORITHMS
from opac2_jax.buffer import Transition
from opac2_jax.run.flags import ConfigError
from opac2_jax.training import precision

ON_CPU = jax.default_backend() == "cpu"


def test_names_and_their_jax_values():
    assert {n: precision.resolve(n) for n in precision.PRECISIONS} == {
        "highest": "highest", "high": "high", "default": "default", "tf32": "TF32_TF32_F32", "bf16": "BF16_BF16_F32"}
    assert precision.resolve("TF32_TF32_F32") == "TF32_TF32_F32"  # what config.json records reads back
    with pytest.raises(precision.PrecisionError, match="one of highest, high, default, tf32, bf16, got 'fp8'"):
        precision.resolve("fp8")


def test_an_unknown_name_is_refused_before_anything_runs():
    with pytest.raises(ConfigError, match=r"--matmul-precision must be one of highest, high, default, tf32, bf16, "
                                          r"got 'float16'"):
        train.check(["--env", "ToyPointGoal", "--matmul-precision", "float16"])
    for name in precision.PRECISIONS:  # every name passes the command line's checks
        assert train.check(["--env", "ToyPointGoal", "--matmul-precision", name]).matmul_precision == name


def _mlp_grad(name: str) -> np.ndarray:
    """The gradient of a 2-layer MLP's output, jitted at precision `name` on the default backend."""
    rng = np.random.default_rng(1)
    w1, w2, x = (rng.standard_normal(s).astype(np.float32) for s in ((32, 64), (64, 8), (16, 32)))
    with jax.default_matmul_precision(precision.resolve(name)):
        g = jax.jit(jax.grad(lambda w: jnp.sum(jnp.tanh(x @ w[0]) @ w[1])))((w1, w2))
    return np.concatenate([np.ravel(a) for a in g])


@pytest.mark.skipif(not ON_CPU, reason="what the CPU backend does with each name")
def test_the_cpu_backend_runs_the_hints_refuses_tf32_and_ignores_bf16():
    fp32 = _mlp_grad("highest")
    for name in ("high", "default"):
        np.testing.assert_array_equal(_mlp_grad(name), fp32)
    np.testing.assert_array_equal(_mlp_grad("bf16"), fp32)  # compiled, yet computed in fp32
    with pytest.raises(ValueError, match="not supported by dot_general on CPU"):
        _mlp_grad("tf32")


@pytest.mark.skipif(not ON_CPU, reason="the CPU's refusals")
def test_the_cpu_refuses_tf32_and_bf16_in_one_line():
    with pytest.raises(precision.PrecisionError) as tf32:
        precision.check("tf32")
    assert str(tf32.value).startswith("--matmul-precision tf32: the cpu backend cannot run TF32_TF32_F32 matmuls")
    with pytest.raises(precision.PrecisionError) as bf16:
        precision.check("bf16")
    assert str(bf16.value).startswith("--matmul-precision bf16: the cpu backend computes BF16_BF16_F32 matmuls in "
                                      "full fp32")
    for text in (str(tf32.value), str(bf16.value)):
        assert "\n" not in text and "use highest there, or run on a GPU" in text
    for name in ("highest", "high", "default"):
        precision.check(name)
    for value in ("TF32_TF32_F32", "BF16_BF16_F32"):  # jax's own names of the two are checked alike
        with pytest.raises(precision.PrecisionError, match=f"^--matmul-precision {precision.short_name(value)}: "):
            precision.check(value)


@pytest.mark.skipif(ON_CPU, reason="needs a backend with TF32 and bf16 matmuls (a GPU)")
def test_reduced_precision_rounds_like_its_inputs():
    assert precision.dot_error("highest") < precision.REDUCED_ERROR
    assert 1e-4 < precision.dot_error("tf32") < 2e-3
    assert 1e-3 < precision.dot_error("bf16") < 1e-2
    for name in precision.EXACT:
        precision.check(name)


def _update_and_physics(name: str):
    """A program holding one OPAC² update at precision `name` beside a matmul of its own (the physics'
    stand-in), as the training chunk holds both."""
    algo = precision.learner_at(ALGORITHMS["opac2"], name)
    ts = algo.init(jax.random.PRNGKey(0), 6, 2, algo.Config(hidden=(16, 16)), algo.HParams())
    n = 8
    batch = Transition(obs=jnp.ones((n, 6)), action=jnp.zeros((n, 2)), incentive=jnp.zeros(n), cost=jnp.zeros(n),
                       next_obs=jnp.ones((n, 6)), terminated=jnp.zeros(n), truncated=jnp.zeros(n))

    def program(ts, batch, key, x):
        return algo.update(ts, batch, key), x @ x

    return jax.jit(program).trace(ts, batch, jax.random.PRNGKey(1), jnp.ones((4, 4)))


@pytest.mark.parametrize("name,lhs", [("tf32", "tf32"), ("bf16", "bf16")])
def test_the_networks_matmuls_and_only_theirs_run_at_the_precision(name, lhs):
    # Lowered for a GPU, which runs both algorithms; lowering needs none.
    text = _update_and_physics(name).lower(lowering_platforms=("cuda",)).as_text()
    dots = [line for line in text.splitlines() if "stablehlo.dot_general" in line]
    at = [d for d in dots if re.search(rf"lhs_precision_type = {lhs}, rhs_precision_type = {lhs}, "
                                       r"accumulation_type = f32", d)]
    assert len(dots) > 10  # the forward and backward passes of the update's networks
    assert len(at) == len(dots) - 1, (len(at), len(dots))
    outside = [d for d in dots if d not in at]
    assert "tensor<4x4xf32>, tensor<4x4xf32>" in outside[0] and "HIGHEST" in outside[0]


def test_fp32_leaves_the_learner_and_its_programs_as_they_are():
    algo = ALGORITHMS["opac2"]
    assert precision.learner_at(algo, "highest") is algo
    text = _update_and_physics("highest").lower().as_text()
    assert "algorithm" not in text
