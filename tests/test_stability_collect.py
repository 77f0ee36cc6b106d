"""results/stability_collect.py: a device call's stability states come home only if they are ahead."""

import importlib.util
import json
import pathlib
import tarfile

import jax
import jax.numpy as jnp
import pytest

from envs_mjx.fidelity_robots import save_run_state

_spec = importlib.util.spec_from_file_location(
    "stability_collect", pathlib.Path(__file__).parents[1] / "results" / "stability_collect.py")
sc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sc)


def _state(folder: pathlib.Path, env: str, steps: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    save_run_state(str(folder / f"{env}.npz"), (jnp.zeros(3),), jax.random.key(0),
                   {"env": env, "batch": 64, "steps_done": steps})


def test_newer_states_replace_older_never_the_reverse(tmp_path):
    home, call = tmp_path / "home", tmp_path / "call"
    _state(home, "CarGoal2", 1500)
    _state(call, "CarGoal2", 250)     # a fresh machine that started over
    _state(call, "DoggoGoal2", 2000)  # new progress
    (call / "DoggoGoal2.npz.tmp.npz").write_bytes(b"a save cut short")  # must be passed over
    lines = sc.collect(call, home)
    assert sc.steps_in(home / "CarGoal2.npz") == 1500 and sc.steps_in(home / "DoggoGoal2.npz") == 2000
    assert any("kept the local state" in x for x in lines)


def test_a_corrupt_state_file_is_refused(tmp_path):
    (tmp_path / "call").mkdir()
    (tmp_path / "call" / "CarGoal2.npz").write_bytes(b"not a zip")
    with pytest.raises(SystemExit, match="not a stability state file"):
        sc.collect(tmp_path / "call", tmp_path / "home")


def test_record_marks_a_partial_run_and_refuses_an_empty_row(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    row = {"env": "CarGoal2", "batch": 64, "steps_done": 4000, "steps_asked": 10000, "nonfinite_env_steps": 0}
    (home / "CarGoal2.json").write_text(json.dumps([dict(row, steps_done=250), row]))
    r = sc.record(home, tmp_path / "s.json", "NVIDIA H100 80GB HBM3", "bench")
    assert not r["finished"] and r["runs"] == [row]
    assert json.loads((tmp_path / "s.json").read_text())["card"] == "NVIDIA H100 80GB HBM3"
    (home / "DoggoGoal2.json").write_text("[]")
    with pytest.raises(SystemExit, match="DoggoGoal2"):
        sc.record(home, tmp_path / "s.json", "card", "bench")


def test_the_compilation_cache_merges_into_the_local_one(tmp_path):
    home, call = tmp_path / "home", tmp_path / "call"
    _state(call, "CarGoal2", 250)
    (home / "xla_cache").mkdir(parents=True)
    (home / "xla_cache" / "old-entry").write_bytes(b"a")
    (tmp_path / "xla_cache").mkdir()
    (tmp_path / "xla_cache" / "new-entry").write_bytes(b"b")
    with tarfile.open(call / "xla_cache.tgz", "w:gz") as t:
        t.add(tmp_path / "xla_cache", arcname="xla_cache")
    lines = sc.collect(call, home)
    assert sorted(p.name for p in (home / "xla_cache").iterdir()) == ["new-entry", "old-entry"]
    assert lines[-1] == "compilation cache: 2 entries"


def _block(env, seed, episodes=192):
    return {"env": env, "seed": seed, "episodes": episodes, "batch": episodes, "steps_done": 1000,
            "nonfinite_env_steps": 0, "robot_z_min": 0.07, "robot_z_max": 0.25, "lowest_robot_geom_centre_z": 0.01,
            "max_abs_qvel": 80.0, "deepest_floor_contact_m": -0.04, "device": "NVIDIA H100 80GB HBM3",
            "env_steps_floor_contact_below": {"-0.01": 3000, "-0.03": 30}}


def test_episode_blocks_are_filed_once_and_the_totals_follow(tmp_path):
    rec, lines = tmp_path / "record.json", tmp_path / "stability_blocks.jsonl"
    rec.write_text(json.dumps({"runs": [{"env": "DoggoGoal2", "batch": 64, "steps_done": 4000, "nonfinite_env_steps": 0,
                                         "robot_z_min": 0.0674, "robot_z_max": 0.26}]}))
    lines.write_text("".join(json.dumps(_block("DoggoGoal2", s)) + "\n" for s in (1000, 1001)))
    r = sc.file_blocks(lines, rec)
    assert [t["episodes"] for t in r["totals"]] == [256 + 384] and r["finished"]
    assert json.loads(rec.read_text())["block_cards"] == ["NVIDIA H100 80GB HBM3"]
    before = rec.read_text()
    lines.write_text(json.dumps(_block("DoggoGoal2", 1001)) + "\n" + json.dumps(_block("CarGoal2", 1000)) + "\n")
    with pytest.raises(SystemExit, match="seed 1001 is in"):
        sc.file_blocks(lines, rec)  # a call's file filed twice counts nothing twice
    lines.write_text(json.dumps({**_block("CarGoal2", 1000), "steps_done": 250}) + "\n")
    with pytest.raises(SystemExit, match="not a whole-episode block"):
        sc.file_blocks(lines, rec)
    lines.write_text("{not json\n")
    with pytest.raises(SystemExit, match="not a file of block summaries"):
        sc.file_blocks(lines, rec)
    assert rec.read_text() == before  # every refusal left the record as it was
    lines.write_text(json.dumps(_block("CarGoal2", 1000)) + "\n")
    r = sc.file_blocks(lines, rec)
    assert not r["finished"] and {t["env"]: t["episodes"] for t in r["totals"]} == {"CarGoal2": 192, "DoggoGoal2": 640}
    table = sc.markdown(r).splitlines()
    assert len(table) == 4 and table[2].startswith("| CarGoal2 | 192 | 192,000 | 0 | 0.07-0.25 |")
    assert "1.56 % / 0.016 % (192,000)" in table[2] and "| 4.00 |" in table[2]  # 3,000 and 30 of 192,000
