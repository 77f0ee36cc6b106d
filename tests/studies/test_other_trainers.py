"""The Brax PPO benchmark's argument checks (no compiling: it refuses before building anything)."""

import importlib.util
import pathlib

import pytest

pytest.importorskip("mujoco_playground", reason="needs the playground extra: pip install -e '.[playground]'")

_SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "studies" / "other_trainers" / "bench_brax_ppo.py"


def _bench():
    spec = importlib.util.spec_from_file_location("bench_brax_ppo", _SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("argv, message", [
    (["--num-envs", "0"], "--num-envs must be >= 1"),
    (["--num-envs", "3"], "must be a multiple of --num-envs"),
    (["--env", "PointGoal3"], "invalid choice"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as e:
        _bench().main([*argv, "--out", str(tmp_path / "out.json")])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists()


def test_existing_output_is_refused(tmp_path, capsys):
    out = tmp_path / "out.json"
    out.write_text("{}")
    with pytest.raises(SystemExit) as e:
        _bench().main(["--out", str(out)])
    assert e.value.code == 2 and "exists" in capsys.readouterr().err
    assert out.read_text() == "{}"
