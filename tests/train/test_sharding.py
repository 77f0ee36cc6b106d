"""The member axis sharded over fake CPU devices equals the 1-device run and resumes, in one process
(4 devices) and over two jax.distributed processes (2 devices each), on the toy env and on PointGoal2
(whose MJX solver runs LAPACK kernels on the CPU backend's shared thread pool)."""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys

import pytest

from tests.train._util import MJX, TOY, assert_records_close, comparable, records, run_train

ROOT = pathlib.Path(__file__).resolve().parents[2]
CACHE = os.environ.get("OPAC2_JAX_CACHE", str(ROOT / ".jax_cache"))


def _env(devices: int, **extra: str) -> dict[str, str]:
    return {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "JAX_PLATFORMS": "cpu",
            "PYTHONPATH": str(ROOT), "JAX_COMPILATION_CACHE_DIR": CACHE,
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1", "JAX_DEFAULT_MATMUL_PRECISION": "highest", **extra}


@pytest.fixture(scope="module")
def sharded(tmp_path_factory):
    """One-device, 4-device, and interrupted-then-resumed 4-device runs of the same 4 members."""
    out = tmp_path_factory.mktemp("sharded")
    res = subprocess.run([sys.executable, str(ROOT / "tests" / "train" / "_sharded_run.py"), str(out)],
                         cwd=ROOT, env=_env(4), capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return out, json.loads(res.stdout.strip().splitlines()[-1])


def test_four_fake_devices(sharded):
    out, info = sharded
    assert sorted(start for _, start in info["placement"]) == [0, 1, 2, 3]  # one member per shard
    assert len({d for d, _ in info["placement"]}) == 4  # on four different devices
    for k in range(4):
        for kind in ("metrics", "eval"):
            # Sharded vs one device: equal to float tolerance (per-device batching changes last bits).
            assert_records_close(records(out / "four", k, kind), records(out / "one", k, kind))
            # Interrupted and resumed while sharded: identical.
            assert comparable(records(out / "part", k, kind)) == comparable(records(out / "four", k, kind))
    assert json.loads((out / "four" / "config.json").read_text())["devices"] == 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _two_processes(*args: str) -> None:
    """train.py as two jax.distributed processes of 2 fake devices each, as two srun tasks would be."""
    addr = f"127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, str(ROOT / "train.py"), *args], cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              env=_env(2, JAX_COORDINATOR_ADDRESS=addr, JAX_NUM_PROCESSES="2", JAX_PROCESS_ID=str(i)))
             for i in range(2)]
    logs = [p.communicate(timeout=900)[0] for p in procs]
    # Both logs: a process that dies early leaves its peer waiting on the coordinator, whose error
    # ("another task died") says nothing of the cause.
    assert [p.returncode for p in procs] == [0, 0], "\n".join(f"--- process {i}:\n{log[-2500:]}"
                                                             for i, log in enumerate(logs))


def test_two_processes_resume(sharded):
    """Each host writes only its own members; stopped and resumed over the same topology, the run
    matches the 1-device run of the same seeds."""
    out, _ = sharded
    run = out / "hosts"
    base = ["--algo", "sac", *TOY, "--num-seeds", "4", "--update-after", "400", "--checkpoint-every", "250",
            "--devices", "all", "--out", str(run)]
    _two_processes(*base, "--total-steps", "250")
    _two_processes("--resume", str(run), "--total-steps", "500", "--no-progress")
    owners = [json.loads((run / "members" / str(k) / "owner.json").read_text())["process"] for k in range(4)]
    assert owners == [0, 0, 1, 1]
    assert json.loads((run / "config.json").read_text())["processes"] == 2
    for k in range(4):
        for kind in ("metrics", "eval"):
            assert_records_close(records(run, k, kind), records(out / "one", k, kind))


@pytest.mark.timeout(1800)  # two MJX compiles (one and two devices) on a 2-core machine
def test_pointgoal2_two_fake_devices(tmp_path):
    """A real MJX env sharded over 2 devices finishes, matches 1 device and resumes exactly."""
    res = subprocess.run([sys.executable, str(ROOT / "tests" / "train" / "_sharded_mjx_run.py"), str(tmp_path)],
                         cwd=ROOT, env=_env(2), capture_output=True, text=True, timeout=1700)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    # The 1-device reference runs here, after the 2-device compile: the smoke run's configuration, so its
    # programs come from the compilation cache once test_smoke.py has run.
    assert run_train(*MJX, "--eval-every", "0", "--checkpoint-every", "0", "--total-steps", "200",
                     "--out", str(tmp_path / "one")) == 0
    for k in range(2):
        two, one = records(tmp_path / "two", k), records(tmp_path / "one", k)
        # The first chunk (two updates) agrees to float32 rounding; a hundred updates later, PointGoal2's
        # critics have amplified the last-bit differences of per-device batching to a few percent.
        assert_records_close(two[:1], one[:1], rtol=1e-5, atol=1e-6)
        assert_records_close(two, one, rtol=5e-2, atol=1e-3, skip=("adv_mean",))
        for got, want in zip(two, one):  # mean(Q - V) nearly cancels: its error is that of Q and V
            scale = abs(want["q_mean"]) + abs(want["v_mean"])
            assert abs(got["adv_mean"] - want["adv_mean"]) <= 5e-2 * scale + 1e-3, (k, got["step"])
        assert comparable(records(tmp_path / "part", k)) == comparable(two)
    assert [r["step"] for r in records(tmp_path / "two", 0)] == [100, 200]
    assert json.loads((tmp_path / "two" / "config.json").read_text())["devices"] == 2
