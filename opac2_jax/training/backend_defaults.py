"""What `auto` means: every option whose default depends on the JAX backend, decided here alone.

Each row gives the choice on a CPU and on a GPU, why, and the tests that run the GPU's choice on a
CPU with a real env (tests/train/test_gpu_defaults.py checks that they exist), so no default
picks a path that no test runs. docs/CONTRACTS.md shows the same table; a test keeps the two equal.
The plan (`opac2_jax.run.plan.for_backend`) reads the table once the backend is known, and
config.json records what it decided. The engine's rule belongs to envs_mjx (`envs_mjx.engine.
resolve_impl`), so Gymnasium and Brax users get the same engine; the row here names it.
"""

from __future__ import annotations

import dataclasses

GPU_BACKENDS = ("gpu", "cuda", "rocm")


@dataclasses.dataclass(frozen=True)
class Row:
    """One backend-dependent default: the flag, its value on a CPU and on a GPU, and why."""

    option: str
    cpu: str
    gpu: str
    why: str
    tests: tuple[str, ...]  # pytest node ids that run the GPU's choice on a CPU with a real env


TABLE: tuple[Row, ...] = (
    Row("--physics impl=auto", "jax", "warp (where warp-lang imports; else jax)",
        "Warp steps only the contacts that touch; on an H200 it steps CarGoal2 at 1,024 envs 44x faster "
        "than the JAX engine (docs/performance.md); on a CPU Warp's kernels are slower than XLA's",
        ("tests/train/test_gpu_defaults.py::test_train_py_under_warp_with_lanes",)),
    Row("--eval-mode auto", "separate", "lanes",
        "a GPU call of a few hundred envs is latency-bound, so lanes riding in the training env call cost "
        "little; on a CPU every lane costs its full step, and separate measured faster there",
        ("tests/train/test_gpu_defaults.py::test_lanes_give_the_separate_evaluators_metrics_on_pointgoal2",
         "tests/train/test_gpu_defaults.py::test_packed_lanes_give_each_tasks_metrics_on_real_envs",
         "tests/train/test_gpu_defaults.py::test_a_lanes_run_of_pointgoal2_resumes_exactly_with_an_evaluation_in_flight",
         "tests/train/test_gpu_defaults.py::test_train_py_under_warp_with_lanes")),
)


def is_gpu(backend: str) -> bool:
    return backend in GPU_BACKENDS


def eval_mode(backend: str) -> str:
    """--eval-mode auto on `backend` (a name of `jax.default_backend()`)."""
    return "lanes" if is_gpu(backend) else "separate"


def markdown() -> str:
    """The table as docs/CONTRACTS.md shows it."""
    lines = ["| option | CPU | GPU | why | CPU tests of the GPU's choice (real envs) |", "|---|---|---|---|---|"]
    for row in TABLE:
        tests = "<br>".join(f"`{t.split('::')[-1]}`" for t in row.tests)
        lines.append(f"| `{row.option}` | {row.cpu} | {row.gpu} | {row.why} | {tests} |")
    return "\n".join(lines)
