"""The env-start study's verdicts, on the toy env and on a name train.py refuses."""

import json

from studies.trainer import env_starts


def test_a_row_passes_only_when_its_run_trained_and_evaluated(tmp_path):
    out = tmp_path / "env_starts.json"
    rc = env_starts.main(["--envs", "ToyPointGoal,NoSuchEnv", "--eval-mode", "separate", "--root", str(tmp_path / "runs"),
                          "--out", str(out)])
    assert rc == 1  # one env failed
    record = json.loads(out.read_text())
    good, bad = record["rows"]
    assert good["passed"] and good["rc"] == 0 and good["steps"] == good["eval_step"] == env_starts.STEPS
    assert good["eval_mode"] == "separate" and good["eval_length"] > 0
    assert not bad["passed"] and bad["rc"] == 2  # train.py's refusal of an unknown env
    assert record["eval_mode"] == "separate" and record["commit"]
