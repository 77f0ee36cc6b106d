"""studies.envs.gym_benchmark at a tiny size: its JSON, the skipped baseline, its argument check, and
the Safety-Gymnasium baseline script where its venv exists.

The run uses tests/envs/test_gym.py's vector configuration (8 envs, 5-step episodes), whose programs
envs_mjx.gym compiles once per process, and leaves out the direct paths (each a compile of its own;
the scan is `studies.envs.benchmark`'s), so in the PointGoal2 group it compiles nothing."""

import json
import pathlib
import subprocess

import pytest

pytest.importorskip("gymnasium", reason="needs the gym extra: pip install -e '.[gym]'")

from studies.envs.gym_benchmark import main  # noqa: E402

pytestmark = [pytest.mark.studies, pytest.mark.mjx_env("PointGoal2")]
ROOT = pathlib.Path(__file__).resolve().parents[2]
SGN_PYTHON = ROOT / ".venv-sgn" / "bin" / "python"


def test_tiny_run_writes_every_path_and_a_skipped_baseline(tmp_path):
    out = tmp_path / "g.json"
    record = main(["--sizes", "8", "--steps", "3", "--repeats", "1", "--direct", "none", "--outputs", "numpy,jax",
                   "--max-episode-steps", "5", "--sgn-venv", str(tmp_path / "absent"), "--out", str(out)])
    data = json.loads(out.read_text())
    assert data == json.loads(json.dumps(record))
    assert data["env"] == "PointGoal2" and data["backend"] == "cpu" and data["command"].endswith(str(out))
    (run,) = data["runs"]
    assert set(run) == {"num_envs", "gym_numpy", "gym_jax", "sgn"}
    for key in ("gym_numpy", "gym_jax"):
        r = run[key]
        assert r["num_envs"] == 8 and r["agent_steps_per_s"] > 0 and len(r["call_s"]) == 1, key
        assert r["ratio_vs_sgn"] is None
    assert run["gym_numpy"]["copy_ms_per_step"] > 0 and 0 < run["gym_numpy"]["copy_frac_of_step"] < 1
    assert "copy_ms_per_step" not in run["gym_jax"]
    assert "no Safety-Gymnasium venv" in run["sgn"]["skipped"]


@pytest.mark.parametrize("argv, message", [(["--outputs", "numpy,pandas"], "valid outputs: numpy, torch, jax"),
                                           (["--direct", "scan,fast"], "valid: scan, loop, none")])
def test_unknown_paths_are_refused(capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.skipif(not SGN_PYTHON.exists(), reason="no Safety-Gymnasium venv at .venv-sgn")
def test_safety_gymnasium_baseline_script():
    res = subprocess.run([str(SGN_PYTHON), str(ROOT / "studies" / "envs" / "sgn_vector_bench.py"), "--num-envs", "2",
                          "--steps", "3", "--warmup", "1", "--modes", "sync"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    data = json.loads(res.stdout.strip().splitlines()[-1])
    assert data["safety_gymnasium"] == "1.0.0" and data["num_envs"] == 2
    assert data["sync"]["agent_steps_per_s"] > 0 and data["sync"]["processes"] == 1
