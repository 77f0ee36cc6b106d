"""The learner's matmul precision: the names `--matmul-precision` takes, the XLA setting each one is,
and a check that the backend computes at it, since a backend that runs a reduced-precision name in
fp32, or cannot run it at all, would otherwise give a run that is not what its config says."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

# --matmul-precision -> jax_default_matmul_precision. highest, high and default are XLA's hints, whose
# meaning is the backend's (on Ampere and newer NVIDIA GPUs high and default allow TF32; on the CPU
# all three are fp32). tf32 and bf16 are dot algorithms, which the backend must run as named: TF32 or
# bf16 inputs, fp32 products and accumulation. Parameters, optimizer state and everything outside
# the matmuls stay fp32.
PRECISIONS = {"highest": "highest", "high": "high", "default": "default",
              "tf32": "TF32_TF32_F32", "bf16": "BF16_BF16_F32"}
EXACT = ("tf32", "bf16")
# A dot of two random 64x64 fp32 matrices is off from float64 by ~2e-7 in fp32 and by these with TF32
# or bf16 inputs (relative to its largest entry); below REDUCED_ERROR a backend ran fp32.
TYPICAL_ERROR = {"tf32": 3e-4, "bf16": 2e-3}
REDUCED_ERROR = 1e-5
# The learner's functions that run networks (init and resets draw weights and run none).
LEARNER_FUNCTIONS = ("update", "act", "q_estimate", "td_error")


class PrecisionError(ValueError):
    """A precision the name does not know, or one the backend would not honour (one line)."""


def resolve(name: str) -> str:
    """The jax_default_matmul_precision value of a --matmul-precision name (such a value passes as is)."""
    if name in PRECISIONS:
        return PRECISIONS[name]
    if name in PRECISIONS.values():
        return name
    raise PrecisionError(f"--matmul-precision must be one of {', '.join(PRECISIONS)}, got {name!r}")


def dot_error(name: str) -> float:
    """How far a dot of two fixed random 64x64 fp32 matrices at `name` lands from float64 on the
    default backend, relative to its largest entry (the fingerprint of the precision that ran)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((64, 64)).astype(np.float32) for _ in range(2))
    with jax.default_matmul_precision(resolve(name)):
        out = np.asarray(jax.jit(jnp.matmul)(a, b), np.float64)
    ref = a.astype(np.float64) @ b.astype(np.float64)
    return float(np.abs(out - ref).max() / np.abs(ref).max())


def short_name(name: str) -> str:
    """The --matmul-precision name of `name` or of its jax value (TF32_TF32_F32 is tf32)."""
    value = resolve(name)
    return next(k for k, v in PRECISIONS.items() if v == value)


def check(name: str) -> None:
    """PrecisionError unless the default backend runs `name` as named: tf32 and bf16 (or their jax
    values) must compile and round like their inputs' format; the XLA hints are taken as they are."""
    name = short_name(name)
    if name not in EXACT:
        return
    import jax

    backend = jax.default_backend()
    try:
        err = dot_error(name)
    except (ValueError, RuntimeError, NotImplementedError) as exc:  # XLA refuses it (the CPU has no TF32 dot)
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PrecisionError(f"--matmul-precision {name}: the {backend} backend cannot run {resolve(name)} "
                             f"matmuls ({reason}); use highest there, or run on a GPU") from None
    if err < REDUCED_ERROR:
        raise PrecisionError(f"--matmul-precision {name}: the {backend} backend computes {resolve(name)} matmuls "
                             f"in full fp32 (a test dot is off by {err:.1e}, where {name} inputs give ~{TYPICAL_ERROR[name]:.0e}), so "
                             "the run would not be what it says; use highest there, or run on a GPU")


def learner_at(algo: Any, name: str) -> Any:
    """`algo` (an `opac2_jax.algos.Algorithm`) with its network-running functions traced at matmul
    precision `name`; the rest of a program (the physics, the buffer) keeps the process's precision.
    Unchanged where the two are the same, so the default programs are exactly those of before."""
    import jax

    value = resolve(name)
    if value == jax.config.jax_default_matmul_precision:
        return algo

    def scoped(fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def at_precision(*args: Any, **kwargs: Any) -> Any:
            with jax.default_matmul_precision(value):
                return fn(*args, **kwargs)
        return at_precision

    return dataclasses.replace(algo, **{f: scoped(getattr(algo, f)) for f in LEARNER_FUNCTIONS})
