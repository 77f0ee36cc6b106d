"""studies.envs.stability_collect: a file of episode blocks is filed once, and the totals follow."""

import json
import pathlib
import subprocess
import sys

import pytest

from studies.envs import stability_collect as sc

pytestmark = pytest.mark.studies
ROOT = pathlib.Path(__file__).resolve().parents[2]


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


def test_the_cli_files_and_prints_and_refuses_with_one_line(tmp_path):
    rec, lines = tmp_path / "record.json", tmp_path / "b.jsonl"
    rec.write_text(json.dumps({"runs": []}))
    lines.write_text(json.dumps(_block("DoggoPush2", 1000)) + "\n")

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "studies.envs.stability_collect", *args, "--record-file", str(rec)],
                              capture_output=True, text=True, cwd=ROOT)

    assert "DoggoPush2: 192 episodes, 0 non-finite" in cli("--blocks", str(lines)).stdout
    assert "| DoggoPush2 | 192 | 192,000 |" in cli("--table").stdout
    again = cli("--blocks", str(lines))
    assert again.returncode != 0 and "seed 1000 is in" in again.stderr.strip().splitlines()[-1]
    assert cli().returncode == 2  # neither --blocks nor --table
