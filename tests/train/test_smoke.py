"""train.py end to end: OPAC² on PointGoal2 for a few thousand steps writes a full run directory;
SAC and TD3 go through the same path on the toy env.

One MJX chunk compile costs ~3 min of a 2-core CI machine, and the env/trainer interface is the
same for every algorithm (the algorithms are tested on their own in tests/algos), so only OPAC²
pays it; the render test reuses this configuration's compiled chunk."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.train._util import SMOKE, TOY, records, run_train


def test_pointgoal2_smoke(tmp_path):
    algo = "opac2"
    out = tmp_path / algo
    rc = run_train("--algo", algo, *SMOKE, "--total-steps", "2000", "--checkpoint-every", "0", "--out", str(out))
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == algo and cfg["env"] == "PointGoal2" and len(cfg["members"]) == 2
    assert cfg["members"][0]["hparams"]["beta"] == pytest.approx(0.075)
    timing = json.loads((out / "timing.json").read_text())
    assert timing["steps"] == 2000 and timing["compile_s"] > 0
    for k in range(2):
        for name in ("metrics.jsonl", "metrics.csv", "eval.jsonl", "eval.csv"):
            assert (out / "members" / str(k) / name).stat().st_size > 0
        train_recs = records(out, k)
        assert [r["step"] for r in train_recs] == [500, 1000, 1500, 2000]
        assert np.isfinite(train_recs[-1]["loss/q"])
        ev = records(out, k, "eval")[-1]
        assert ev["eval/length"] == 1000 and ev["eval_det/length"] == 1000
        assert ev["eval/reward"] == pytest.approx(ev["eval/incentive"] - 0.075 * ev["eval/cost"], abs=1e-3)
        assert np.isfinite(ev["diag/q_error"])
    # Two seeds are two different learners.
    assert records(out, 0)[-1]["loss/q"] != records(out, 1)[-1]["loss/q"]


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_toy_smoke(tmp_path, algo):
    out = tmp_path / algo
    assert run_train("--algo", algo, *TOY, "--num-seeds", "2", "--total-steps", "1000", "--out", str(out)) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == algo and len(cfg["members"]) == 2
    for k in range(2):
        train_recs = records(out, k)
        assert [r["step"] for r in train_recs] == [250, 500, 750, 1000]
        assert np.isfinite(train_recs[-1]["loss/q"]) and train_recs[-1]["updates"] > 0
        ev = records(out, k, "eval")[-1]
        assert ev["step"] == 1000 and np.isfinite(ev["eval/reward"]) and np.isfinite(ev["diag/q_error"])
    assert records(out, 0)[-1]["loss/q"] != records(out, 1)[-1]["loss/q"]
