"""The precision study on synthetic runs whose answer is known: the same learning gives a difference
of 0 whose CI holds it, a shifted one the shift over the reference incentive, a run cut short
compares at its own budget, and what differs between the runs besides the precision is listed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from opac2_jax.report import reference_scores as refs
from studies.trainer import precision_equivalence as pe
from tests.synthetic_runs import make_run

SEEDS = (0, 1, 2, 3, 4)


def _run(root: Path, precision: str, bias: float = 10.0, n_evals: int = 6, commit: str = "abc1234") -> Path:
    run = make_run(root / precision, "opac2", "PointGoal2", seeds=SEEDS, bias=bias, n_evals=n_evals)
    config = json.loads((run / "config.json").read_text())
    config["train_config"] = {"matmul_precision": precision}
    config["versions"] = {"jax": "0.11.2", "mujoco-mjx": "4.2.0" if precision != "highest" else "3.17.0"}
    (run / "config.json").write_text(json.dumps(config))
    (run / "commit.txt").write_text(commit + "\n")
    (run / "card.txt").write_text("NVIDIA H200\n")
    return run


def test_the_same_learning_differs_by_nothing(tmp_path):
    out = pe.compare(_run(tmp_path, "highest"), _run(tmp_path, "tf32"), reps=500)
    entry = out["metrics"]["eval/reward"]
    assert entry["groups"] == {"reference": "opac2", "candidate": "opac2 matmul_precision=tf32"}
    ref_iqm, cand_iqm = (entry["aggregate"][k]["reward"]["iqm"] for k in ("reference", "candidate"))
    assert ref_iqm["point"] == cand_iqm["point"] and ref_iqm["low"] < ref_iqm["point"] < ref_iqm["high"]
    diff = entry["difference"]["reward"]
    assert diff["point"] == pytest.approx(0.0) and diff["holds_zero"] and diff["low"] < 0 < diff["high"]
    assert out["budget_step"] == 6000 and not out["cut_short"]
    assert out["differences"] == ["engine: jax against warp", "matmul_precision: highest against tf32",
                                  "mujoco-mjx: 3.17.0 against 4.2.0"]
    assert out["runs"]["reference"]["engine"] == "jax" and out["runs"]["candidate"]["engine"] == "warp"


def test_a_shift_in_learning_is_the_shift_over_the_reference_incentive(tmp_path):
    out = pe.compare(_run(tmp_path, "highest"), _run(tmp_path, "bf16", bias=30.0, commit="def5678"), reps=500)
    diff = out["metrics"]["eval/reward"]["difference"]
    incentive = refs.ppo_reference("PointGoal2").ret  # the normalisation's reference (22.5)
    assert diff["reward"]["point"] == pytest.approx(20.0 / incentive)  # the same seeds, 20 more incentive each
    assert not diff["reward"]["holds_zero"] and diff["reward"]["low"] > 0
    assert diff["cost"]["point"] == pytest.approx(0.0)  # the law's cost does not depend on the bias
    assert "commit: abc1234 against def5678" in out["differences"]


def test_a_run_cut_short_compares_at_its_budget(tmp_path):
    reference, candidate = _run(tmp_path, "highest"), _run(tmp_path, "tf32", n_evals=4)
    out = pe.compare(reference, candidate, last_k=2, reps=200)
    assert out["budget_step"] == 4000 and out["cut_short"]
    # both final scores are the means of evaluations 3 and 4: the same learning, no difference
    assert out["metrics"]["eval/reward"]["difference"]["reward"]["point"] == pytest.approx(0.0)
    assert out["runs"]["reference"]["last_eval_step"] == 6000


def test_the_cli_writes_json_and_markdown_and_refuses_a_non_comparison(tmp_path, capsys):
    reference, candidate = _run(tmp_path, "highest"), _run(tmp_path, "tf32")
    dest = tmp_path / "out" / "precision_tf32.json"
    assert pe.main([str(reference), str(candidate), "--reps", "200", "--out", str(dest)]) == 0
    doc = json.loads(dest.read_text())
    assert set(doc["metrics"]) == {"eval/reward"} and "eval_det/reward" in doc["notes"][0]
    text = dest.with_suffix(".md").read_text()
    assert "# Matmul precision: tf32 against highest" in text and "| eval/reward | difference |" in text
    assert "holds 0: no difference found at 5 against 5 seeds" in text
    capsys.readouterr()
    assert pe.main([str(reference), str(_run(tmp_path / "again", "highest")), "--out", str(dest)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "do not differ in matmul precision" in err[0]
    assert pe.main([str(reference), str(tmp_path / "none"), "--out", str(dest)]) == 2
