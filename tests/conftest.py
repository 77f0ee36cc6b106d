"""Test-wide setup: CPU only, a persistent compilation cache shared with child processes, float32
determinism, and the pytest-xdist groups that keep each compiled MJX program in one worker."""

import os
import pathlib

import pytest

_CACHE = pathlib.Path(os.environ.get("OPAC2_JAX_CACHE", pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"))
_CACHE.mkdir(parents=True, exist_ok=True)

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
os.environ.pop("OPAC2_JAX_CACHE_DIR", None)  # train.py's own cache setting, ahead of the one below
# Read by jax here and in every child process (train.py runs, sweeps, the renderer): a program one
# process compiled is loaded by the next instead of compiled again.
os.environ["JAX_COMPILATION_CACHE_DIR"] = str(_CACHE)
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "1"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
os.environ["JAX_DEFAULT_MATMUL_PRECISION"] = "highest"  # part of every program, hence of its cache key

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
jax.config.update("jax_default_matmul_precision", "highest")

# Work units that start first, the longest first, so that no long one is left for the end of the
# run (pytest-xdist hands out the rest in collection order as workers come free). The sharded run
# starts with the smoke run beside it: the sharded run's 1-device reference, its last part, then
# loads the smoke run's programs from the compilation cache.
FIRST = ("tests/train/test_gpu_defaults.py", "tests/train/test_sharding.py", "gpu-defaults-warp",
         "tests/train/test_smoke.py", "toy-trainer", "env-PointGoal2",
         "tests/envs/test_warp.py", "env-CarGoal2", "env-DoggoGoal2", "tests/envs/test_playground.py",
         "env-CarButton2", "env-CarPush2", "env-PointButton2", "env-PointPush2")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "mjx_env(name=None): the test runs the shared compiled programs of env `name` (default: its "
        "`name` or `env_name` parameter); all such tests of one env run in one xdist worker")


def group_of(item: pytest.Item) -> str:
    """The xdist work unit of a test: its env's group if it runs an env's shared programs, else its file."""
    mark = item.get_closest_marker("mjx_env")
    if mark is None:
        return item.nodeid.split("::")[0]
    if mark.args:
        return f"env-{mark.args[0]}"
    params = getattr(item, "callspec", None)
    params = params.params if params is not None else {}
    name = params.get("name", params.get("env_name"))
    if name is None:
        raise pytest.UsageError(f"{item.nodeid}: mjx_env needs an env name or a `name`/`env_name` parameter")
    return f"env-{name}"


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tags every test with its xdist group and puts the FIRST groups at the front (order kept within)."""
    groups = {}
    for item in items:
        mark = item.get_closest_marker("xdist_group")
        groups[item.nodeid] = mark.args[0] if mark is not None and mark.args else group_of(item)
        if mark is None:
            item.add_marker(pytest.mark.xdist_group(groups[item.nodeid]))
    rank = {g: i for i, g in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(groups[item.nodeid], len(FIRST)))
