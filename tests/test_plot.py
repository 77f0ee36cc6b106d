"""The plot CLI renders every figure from a small synthetic run directory and survives missing data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from opac2_jax.report import load
from opac2_jax.report import plot, stats
from tests.synthetic_runs import make_run, make_suite

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
EXPECTED = [
    "curves_reward.png", "curves_cost.png", "curves_incentive.png", "iqm.png", "iqm_curve.png",
    "diag_q_error.png", "diag_q_error_norm.png", "diag_td_val_var.png",
    "diagnostics_PointGoal2.png", "diagnostics_CarButton2.png",
]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    root = tmp_path_factory.mktemp("plots")
    runs = make_suite(root / "runs")
    out = root / "figs"
    code = plot.main([*map(str, runs), "--out", str(out), "--reps", "100", "--last-k", "3"])
    return out, code


def test_all_figures_written_and_non_empty(rendered: tuple[Path, int]) -> None:
    out, code = rendered
    assert code == 0
    for name in EXPECTED:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name


def test_sac_without_td_variance_is_noted_not_fatal(rendered: tuple[Path, int]) -> None:
    # The synthetic sac runs log diag/td_val_var as NaN: opac2's curve is drawn, sac's is absent.
    out, _ = rendered
    assert (out / "diag_td_val_var.png").stat().st_size > 0
    notes = (out / "plot_notes.txt").read_text()
    assert "diag_td_val_var.png: PointGoal2: sac has no finite diag/td_val_var" in notes
    assert "opac2 has no finite" not in notes


def test_missing_keys_skip_panel_and_figure(tmp_path: Path) -> None:
    run = make_run(tmp_path / "runs", "td3", "PointGoal2", seeds=(0, 1))
    other = make_run(tmp_path / "runs", "td3", "CarGoal2", seeds=(0,))
    for path in (other / "members" / "0").glob("eval.jsonl"):
        records = [json.loads(line) for line in path.read_text().splitlines()]
        path.write_text("".join(json.dumps({k: v for k, v in r.items() if not k.startswith("diag/")}) + "\n"
                                for r in records))
    members = load.load_runs([run, other])
    colors = plot.group_colors([m.group for m in members])
    notes: list[str] = []
    made = plot.per_env_figure(members, "diag/q_error", "Q error", "Q error", False, True, colors,
                               tmp_path / "q.png", notes)
    assert made is not None and made.stat().st_size > 0
    assert any("CarGoal2 has no finite diag/q_error" in n for n in notes)
    skipped = plot.per_env_figure(members, "diag/not_logged", "x", "x", False, False, colors,
                                  tmp_path / "none.png", notes)
    assert skipped is None and not (tmp_path / "none.png").exists()
    assert any("no member logged diag/not_logged" in n for n in notes)


def test_mean_std_curve_interpolates_misaligned_steps(tmp_path: Path) -> None:
    a = make_run(tmp_path / "a", "sac", "PointGoal2", seeds=(0,), n_evals=4, step_size=1000)
    b = make_run(tmp_path / "b", "sac", "PointGoal2", seeds=(0,), n_evals=2, step_size=1500)
    members = load.load_runs([a, b])
    steps, mu, sd = stats.mean_std_curve(members, "eval/incentive")
    assert steps.tolist() == [1000.0, 1500.0, 2000.0, 3000.0, 4000.0]
    # run a: 10 + t at step 1000 t; run b: 10 + t at step 1500 t -> at 3000 both are 13 vs 12.
    assert mu[3] == pytest.approx(12.5) and sd[3] == pytest.approx(np.std([13.0, 12.0], ddof=1))
    assert np.isnan(sd[0]) and mu[0] == pytest.approx(11.0)  # only run a covers step 1000
    assert np.isnan(sd[-1])


def test_plot_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "not_a_run").mkdir()
    assert plot.main([str(tmp_path / "not_a_run"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("opac2_jax.plot: error:") and "no config.json" in err
