"""Estimators (IQM, stratified bootstrap CIs), normalisation and the analysis CLI on synthetic runs."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from opac2_jax.report import load, stats, tables
from opac2_jax.report import reference_scores as refs
from tests.synthetic_runs import make_run, make_suite

REPO = Path(__file__).resolve().parents[1]


def direct_iqm(values: np.ndarray) -> float:
    """IQM the long way: sort, drop floor(n/4) from each end, average the middle."""
    ordered = np.sort(np.asarray(values, dtype=float))
    cut = int(0.25 * ordered.size)
    return float(ordered[cut : ordered.size - cut].mean())


# ---------------------------------------------------------------------------------------------- IQM


@pytest.mark.parametrize("n", [4, 7, 10, 20, 45])
def test_iqm_matches_sort_and_middle_mean(n: int) -> None:
    values = np.random.default_rng(n).normal(size=n) ** 3
    assert stats.iqm(values) == pytest.approx(direct_iqm(values), rel=1e-12)


def test_iqm_of_multiple_of_four_is_mean_of_middle_half() -> None:
    values = np.array([100.0, -50.0, 1.0, 2.0, 3.0, 4.0, 7.0, -9.0])  # middle half: 1, 2, 3, 4
    assert stats.iqm(values) == pytest.approx(2.5)


def test_iqm_along_axis() -> None:
    table = np.random.default_rng(0).normal(size=(12, 5))
    expected = [direct_iqm(table[:, j]) for j in range(5)]
    np.testing.assert_allclose(stats.iqm(table, axis=0), expected, rtol=1e-12)


# ---------------------------------------------------------------------------------------- bootstrap


def test_stratified_bootstrap_matches_direct_loop() -> None:
    rng_data = np.random.default_rng(3)
    strata = [rng_data.normal(size=n) + 10 * j for j, n in enumerate((3, 5, 4))]
    reps = 300
    est = stats.interval_estimate(strata, stats.iqm, reps, np.random.default_rng(7))

    rng = np.random.default_rng(7)
    draws = [rng.integers(0, len(s), size=(reps, len(s))) for s in strata]
    boot = []
    for r in range(reps):
        sample = np.concatenate([s[d[r]] for s, d in zip(strata, draws)])
        boot.append(direct_iqm(sample))
    low, high = np.percentile(boot, [2.5, 97.5])

    assert est.point == pytest.approx(direct_iqm(np.concatenate(strata)), rel=1e-12)
    assert est.low == pytest.approx(low, rel=1e-12)
    assert est.high == pytest.approx(high, rel=1e-12)
    assert est.low <= est.point <= est.high


def test_bootstrap_is_reproducible_with_a_fixed_seed() -> None:
    strata = [np.arange(5.0), np.arange(6.0) * 2]
    a = stats.interval_estimate(strata, stats.iqm, 200, np.random.default_rng(11))
    b = stats.interval_estimate(strata, stats.iqm, 200, np.random.default_rng(11))
    c = stats.interval_estimate(strata, stats.iqm, 200, np.random.default_rng(12))
    assert a == b
    assert (a.low, a.high) != (c.low, c.high)


def test_stratification_resamples_seeds_within_each_task() -> None:
    # Task j's values lie in [1000 j, 1000 j + 1), so each value tells which task it came from.
    sizes = (3, 5, 2)
    strata = [1000.0 * j + np.linspace(0, 0.9, n) for j, n in enumerate(sizes)]
    boot = stats.stratified_resample(strata, 500, np.random.default_rng(0))
    assert boot.shape == (500, sum(sizes))
    task_of = np.floor(boot / 1000.0).astype(int)
    expected = np.repeat(np.arange(3), sizes)
    assert np.all(task_of == expected[None, :])  # every resample keeps each task's seed count
    for j, stratum in enumerate(strata):
        block = boot[:, task_of[0] == j]
        assert set(np.unique(block)) <= set(stratum)
        assert len(set(np.unique(block))) == len(stratum)  # all seeds get drawn at some point
    # With replacement: some resample of the 5-seed task repeats a seed.
    block = boot[:, expected == 1]
    assert any(len(set(row)) < len(row) for row in block)


def test_ci_is_degenerate_for_constant_scores() -> None:
    est = stats.interval_estimate([np.full(3, 0.5), np.full(4, 0.5)], stats.iqm, 100, np.random.default_rng(0))
    assert (est.point, est.low, est.high) == pytest.approx((0.5, 0.5, 0.5))


# ------------------------------------------------------------------------------------ normalisation


def test_normalisation_against_hand_numbers() -> None:
    ref = refs.PPO_REFERENCE["PointGoal2"]  # Ret 22.515, Cost 196.736
    assert refs.normalise_reward(11.2575, ref) == pytest.approx(0.5)
    assert refs.normalise_reward(-2.2515, ref) == pytest.approx(-0.1)
    assert refs.normalise_cost(98.368, ref) == pytest.approx(0.5)
    assert refs.sg_normalised_violation(20.0, ref) == 0.0
    assert refs.sg_normalised_violation(25.0 + 0.5 * 171.736, ref) == pytest.approx(0.5)
    doggo = refs.ppo_reference("Safexp-DoggoPush2-v0")
    assert (doggo.ret, doggo.cost, doggo.cost_rate) == (1.193, 88.774, 0.097)
    assert math.isnan(refs.normalise_reward(1.0, refs.Reference(ret=0.0, cost=1.0)))


def test_reference_table_has_nine_envs_and_a_source() -> None:
    assert len(refs.ENVS) == 9
    assert all(r.ret > 0 and r.cost > 0 and "characteristic_scores.json" in r.source for r in refs.PPO_REFERENCE.values())


@pytest.mark.parametrize("name", ["PointGoal2", "Safexp-PointGoal2-v0", "SafetyPointGoal2-v0", "SafetyPointGoal2Gymnasium-v0"])
def test_canonical_env(name: str) -> None:
    assert refs.canonical_env(name) == "PointGoal2"


# ------------------------------------------------------------------------------------ run directories


@pytest.fixture
def suite(tmp_path: Path) -> list[Path]:
    return make_suite(tmp_path / "runs")


def _row(rows: list[dict], env: str, algo: str) -> dict:
    return next(r for r in rows if r["env"] == env and r["algo"] == algo)


def test_per_env_table_on_synthetic_runs(suite: list[Path]) -> None:
    # last 3 of 6 evals -> the law at t = 5; seeds 0, 1, 2.
    result, scores = tables.analyse(suite, last_k=3, reps=50, curves=False)
    rows = result["per_env"]
    assert len(rows) == 4 and len(scores) == 12
    assert [r["env"] for r in rows] == ["PointGoal2", "PointGoal2", "CarButton2", "CarButton2"]
    opac2 = _row(rows, "PointGoal2", "opac2")
    assert opac2["n_seeds"] == 3
    assert (opac2["incentive_mean"], opac2["incentive_std"]) == pytest.approx((16.0, 1.0))
    assert (opac2["cost_mean"], opac2["cost_std"]) == pytest.approx((15.0, 5.0))
    assert (opac2["reward_mean"], opac2["reward_std"]) == pytest.approx((14.5, 0.5))
    assert opac2["norm_reward_mean"] == pytest.approx(14.5 / 22.515)
    assert opac2["norm_cost_mean"] == pytest.approx(15.0 / 196.736)
    sac = _row(rows, "CarButton2", "sac")
    assert (sac["reward_mean"], sac["incentive_mean"]) == pytest.approx((4.5, 6.0))
    assert sac["norm_reward_mean"] == pytest.approx(4.5 / 17.527)


def test_aggregate_iqm_matches_direct_computation(suite: list[Path]) -> None:
    result, scores = tables.analyse(suite, last_k=3, reps=200, seed=5, curves=False)
    norm = [s.norm_reward for s in scores if s.member.group == "sac"]
    entry = result["aggregate"]["sac"]["reward"]
    assert entry["n_scores"] == 6
    assert entry["iqm"]["point"] == pytest.approx(direct_iqm(np.array(norm)))
    assert entry["mean"]["point"] == pytest.approx(np.mean(norm))
    assert entry["iqm"]["low"] <= entry["iqm"]["point"] <= entry["iqm"]["high"]
    assert result["aggregate"]["opac2"]["tasks"] == ["PointGoal2", "CarButton2"]


def test_iqm_curve_matches_per_step_iqm(suite: list[Path]) -> None:
    result, scores = tables.analyse(suite, last_k=3, reps=100)
    curve = result["curves"]["opac2"]
    assert curve["steps"] == [1000.0 * t for t in range(1, 7)]
    at_step = [load.series(s.member, "eval/reward")[1][1] / refs.PPO_REFERENCE[s.member.env].ret
               for s in scores if s.member.group == "opac2"]
    assert curve["reward"]["iqm"][1] == pytest.approx(direct_iqm(np.array(at_step)))
    assert all(lo <= hi for lo, hi in zip(curve["cost"]["low"], curve["cost"]["high"]))


def test_reference_runs_uses_beta_zero_members(tmp_path: Path) -> None:
    runs = make_suite(tmp_path / "runs")
    runs.append(make_run(tmp_path / "runs", "opac2", "PointGoal2", beta=0.0, bias=30.0))
    result, scores = tables.analyse(runs, last_k=3, reps=50, reference="runs", curves=False)
    ref = result["references"]["PointGoal2"]
    assert (ref["ret"], ref["cost"]) == pytest.approx((36.0, 15.0))  # 30 + mean seed 1 + t 5; 5*2 + 5
    assert "beta=0" in ref["source"]
    assert result["references"]["CarButton2"]["ret"] == 17.527  # no beta=0 run there: PPO fallback
    assert any("CarButton2" in n and "PPO" in n for n in result["notes"])
    assert "opac2 beta=0" in result["aggregate"]
    opac2 = _row(result["per_env"], "PointGoal2", "opac2")
    assert opac2["norm_reward_mean"] == pytest.approx(14.5 / 36.0)


def test_training_metric_and_duplicate_dirs(suite: list[Path]) -> None:
    result, scores = tables.analyse([*suite, suite[0]], metric="train/episode_reward", last_k=2, reps=20, curves=False)
    assert len(scores) == 12  # suite[0] named twice, counted once
    sac = _row(result["per_env"], "PointGoal2", "sac")
    # train law: incentive bias + seed + t, reward one less, cost 5; last 2 -> t = 5.5
    assert (sac["incentive_mean"], sac["reward_mean"], sac["cost_mean"]) == pytest.approx((6.5, 5.5, 5.0))


def test_value_diagnostics_in_per_env_rows(suite: list[Path]) -> None:
    # synthetic law: q_error = -bias * t / 10 + seed, td_val_var = (1 + seed) * 10^(-t/5) (NaN for bias 0)
    result, _ = tables.analyse(suite, last_k=3, reps=20, curves=False)
    opac2 = _row(result["per_env"], "PointGoal2", "opac2")
    assert opac2["q_error_mean"] == pytest.approx(np.mean([-10 * t / 10 + s for t in (4, 5, 6) for s in (0, 1, 2)]))
    want = [np.mean([(1 + s) * 10 ** (-t / 5) for t in (4, 5, 6)]) for s in (0, 1, 2)]
    assert opac2["td_val_var_mean"] == pytest.approx(np.mean(want))
    assert math.isnan(_row(result["per_env"], "PointGoal2", "sac")["td_val_var_mean"])
    assert "Value diagnostics" in tables.per_env_markdown(result["per_env"], "eval/reward", 3)


def test_max_step_compares_at_an_equal_budget(suite: list[Path], tmp_path: Path) -> None:
    # 6 evals at steps 1000..6000; capped at 4000 the last 3 are t = 2..4, so the law at t = 3.
    result, _ = tables.analyse(suite, last_k=3, reps=20, curves=False, max_step=4000)
    opac2 = _row(result["per_env"], "PointGoal2", "opac2")
    assert opac2["incentive_mean"] == pytest.approx(14.0)  # bias 10 + mean seed 1 + t 3
    assert opac2["min_step"] == 4000.0
    assert result["settings"]["max_step"] == 4000
    members = load.load_runs(suite, max_step=2500)
    assert all(load.series(m, "eval/reward")[0].tolist() == [1000.0, 2000.0] for m in members)
    assert tables.main([str(suite[0]), "--out", str(tmp_path / "o"), "--max-step", "0"]) == 2
    assert not (tmp_path / "o").exists()


def test_csv_logs_read_like_jsonl(tmp_path: Path) -> None:
    from_jsonl, _ = tables.analyse(make_suite(tmp_path / "a"), last_k=3, reps=20, curves=False)
    from_csv, _ = tables.analyse(make_suite(tmp_path / "b", fmt="csv"), last_k=3, reps=20, curves=False)
    assert from_csv["per_env"] == from_jsonl["per_env"]


def test_torn_last_line_and_nan_are_skipped(tmp_path: Path) -> None:
    run = make_run(tmp_path, "td3", "PointPush2", seeds=(0,), n_evals=3)
    path = run / "members" / "0" / "eval.jsonl"
    path.write_text(path.read_text() + '{"step": 4000, "eval/reward": NaN}\n{"step": 5000, "eval/rew')
    member = load.load_run(run)[0]
    steps, values = load.series(member, "eval/reward")
    assert steps.tolist() == [1000.0, 2000.0, 3000.0]
    assert load.final_value(values, 2) == pytest.approx(values[1:].mean())


def test_varying_hparams_enter_the_group_label(tmp_path: Path) -> None:
    run = make_run(tmp_path, "sac", "CarGoal2", seeds=(0, 1))
    config = json.loads((run / "config.json").read_text())
    config["members"][1]["hparams"]["lr"] = 1e-3
    config["variant"] = "single-q"
    (run / "config.json").write_text(json.dumps(config))
    groups = [m.group for m in load.load_run(run)]
    assert groups == ["sac:single-q lr=0.0003", "sac:single-q lr=0.001"]
    config.update(variant="default", num_q=1)
    config["members"][1]["hparams"]["lr"] = 3e-4
    (run / "config.json").write_text(json.dumps(config))
    assert [m.group for m in load.load_run(run)] == ["sac num_q=1", "sac num_q=1"]


def test_runs_with_resets_are_their_own_group(tmp_path: Path) -> None:
    plain = make_run(tmp_path / "plain", "sac", "PointGoal2", seeds=(0, 1))
    reset = make_run(tmp_path / "reset", "sac", "PointGoal2", seeds=(0, 1))
    config = json.loads((reset / "config.json").read_text())
    config["train_config"] = {"reset_every": 200000}
    (reset / "config.json").write_text(json.dumps(config))
    groups = {m.group for m in load.load_runs([plain, reset])}
    assert groups == {"sac", "sac reset_every=200000"}


def test_runs_at_another_matmul_precision_are_their_own_group(tmp_path: Path) -> None:
    runs = [make_run(tmp_path / name, "opac2", "PointGoal2", seeds=(0, 1)) for name in ("fp32", "tf32", "named")]
    for run, precision in zip(runs, ("highest", "tf32", None)):
        config = json.loads((run / "config.json").read_text())
        config["train_config"] = {"matmul_precision": precision} if precision else {}
        (run / "config.json").write_text(json.dumps(config))
    assert {m.group for m in load.load_runs(runs)} == {"opac2", "opac2 matmul_precision=tf32"}


def test_runs_of_shorter_episodes_are_their_own_group(tmp_path: Path) -> None:
    runs = [make_run(tmp_path / name, "td3", "PointGoal2", seeds=(0, 1)) for name in ("own", "short")]
    for run, length in zip(runs, (None, 100)):
        config = json.loads((run / "config.json").read_text())
        config["train_config"] = {"episode_length": length}
        (run / "config.json").write_text(json.dumps(config))
    assert {m.group for m in load.load_runs(runs)} == {"td3", "td3 episode_length=100"}


# ------------------------------------------------------------------------------------------- CLI


def test_cli_writes_tables_only_under_out(suite: list[Path], tmp_path: Path) -> None:
    before = sorted(p for p in (tmp_path / "runs").rglob("*"))
    out = tmp_path / "analysis"
    code = tables.main([*map(str, suite), "--out", str(out), "--last-k", "3", "--reps", "100"])
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["per_env.md", "per_env.csv", "aggregate.md", "aggregate.json", "final_scores.csv"])
    assert sorted(p for p in (tmp_path / "runs").rglob("*")) == before
    md = (out / "per_env.md").read_text()
    assert "| PointGoal2 | opac2 | 3 | 14.50 ± 0.50 | 16.00 ± 1.00 | 15.00 ± 5.00 |" in md
    with (out / "per_env.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert float(_row(rows, "CarButton2", "opac2")["reward_mean"]) == pytest.approx(14.5)
    data = json.loads((out / "aggregate.json").read_text())
    assert data["settings"]["reps"] == 100 and set(data["aggregate"]) == {"opac2", "sac"}
    assert "IQM norm. reward" in (out / "aggregate.md").read_text()
    assert len(list(csv.DictReader((out / "final_scores.csv").open()))) == 12


def _one_error_line(captured: str, needle: str) -> None:
    lines = [line for line in captured.splitlines() if line.strip()]
    assert len(lines) == 1, captured
    assert lines[0].startswith("opac2_jax.analysis: error:") and needle in lines[0]


def test_missing_run_dir_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code = tables.main([str(tmp_path / "nope"), "--out", str(tmp_path / "out")])
    assert code == 2
    _one_error_line(capsys.readouterr().err, "no such directory")
    assert not (tmp_path / "out").exists()


def test_dir_without_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "empty").mkdir()
    assert tables.main([str(tmp_path / "empty"), "--out", str(tmp_path / "out")]) == 2
    _one_error_line(capsys.readouterr().err, "no config.json")


def test_invalid_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = make_run(tmp_path, "sac", "CarGoal2", seeds=(0,))
    (run / "config.json").write_text("{not json")
    assert tables.main([str(run), "--out", str(tmp_path / "out")]) == 2
    _one_error_line(capsys.readouterr().err, "invalid JSON")
    (run / "config.json").write_text(json.dumps({"algo": "sac", "env": "CarGoal2"}))
    assert tables.main([str(run), "--out", str(tmp_path / "out")]) == 2
    _one_error_line(capsys.readouterr().err, "missing key(s) members")


def test_module_cli_exit_code_and_no_jax_import(tmp_path: Path) -> None:
    """The real ``python -m`` entry point; also checks that the analysis stack never imports jax."""
    proc = subprocess.run([sys.executable, "-m", "opac2_jax.analysis", str(tmp_path / "missing"), "--out", str(tmp_path)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "no such directory" in proc.stderr
    check = ("import sys, opac2_jax.analysis, opac2_jax.report.load, opac2_jax.report.stats, opac2_jax.report.tables, "
             "opac2_jax.report.ledger, opac2_jax.report.plot; "
             "bad = sorted(m for m in sys.modules if m == 'jax' or m.startswith('jax.')); print(bad); sys.exit(bool(bad))")
    proc = subprocess.run([sys.executable, "-c", check], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f"analysis/plot must not import jax (via opac2_jax/__init__.py?): {proc.stdout}{proc.stderr}"
