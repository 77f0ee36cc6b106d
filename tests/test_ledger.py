"""The Fig. 2 ledger (`opac2_jax.report.ledger`): complete, cut and unrun cells of synthetic run folders,
its CLI, and the ledger committed in results/ against what the generator makes of results/ now."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from opac2_jax import analysis
from opac2_jax.report import ledger
from tests.synthetic_runs import make_run, write_provenance

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "results"


@pytest.fixture
def root(tmp_path: Path) -> Path:
    """A results tree with one complete cell (and a shorter second run of it), one cut cell, a run
    outside the cells (periodic resets) and everything else unrun."""
    top = tmp_path / "results"
    done = make_run(top / "a", "opac2", "PointGoal2",
                    config_extra={"engine": "jax", "train_config": {"eval_mode": "separate"}})
    write_provenance(done, "abc1234", "Test GPU", exit_line="exit 0 wall_s 42")
    cut = make_run(top / "a", "sac", "PointGoal2", n_evals=3, total_steps=6000,
                   config_extra={"physics": {"impl": "jax"}})
    write_provenance(cut, "def5678", "Test GPU", timing={"compile_s": 1.0, "train_s": 2.0, "eval_s": 3.4,
                                                           "eval_mode": "lanes"})
    make_run(top / "b", "opac2", "PointGoal2", seeds=(0,), n_evals=2, total_steps=6000)
    make_run(top / "c", "opac2", "CarButton2", config_extra={"train_config": {"reset_every": 200000}})
    return top


def _row(text: str, env: str, algo: str) -> str:
    """The ledger table's row of one cell."""
    [line] = [ln for ln in text.splitlines() if ln.startswith(f"| {env} | {algo} |")]
    return line


def test_cells_complete_cut_and_unrun(root: Path) -> None:
    cells, outside = ledger.build_ledger(root)
    assert [(c.env, c.algo) for c in cells][:4] == [("PointGoal2", "opac2"), ("PointGoal2", "sac"),
                                                   ("PointGoal2", "td3"), ("PointButton2", "opac2")]
    assert len(cells) == 27
    by_key = {(c.env, c.algo): c for c in cells}
    assert by_key["PointGoal2", "opac2"].status == "complete"
    assert by_key["PointGoal2", "opac2"].run.path == "a/opac2_PointGoal2"
    assert [r.path for r in by_key["PointGoal2", "opac2"].others] == ["b/opac2_PointGoal2"]
    assert by_key["PointGoal2", "sac"].status == "cut at step 3,000"
    assert sum(c.status == "unrun" for c in cells) == 25
    assert [(r.path, r.group) for r in outside] == [("c/opac2_CarButton2", "opac2 reset_every=200000")]


def test_markdown_rows(root: Path) -> None:
    text = ledger.ledger_markdown(*ledger.build_ledger(root))
    assert text.startswith("1 of 27 cells complete, 1 cut, 25 unrun.\n")
    assert _row(text, "PointGoal2", "opac2") == (
        "| PointGoal2 | opac2 | complete | 3 | 6,000 / 6,000 | abc1234 | Test GPU | jax | separate | 42 s "
        "| `a/opac2_PointGoal2/` |")
    assert _row(text, "PointGoal2", "sac") == (
        "| PointGoal2 | sac | cut at step 3,000 | 3 | 3,000 / 6,000 | def5678 | Test GPU | jax | lanes | ≥ 6 s "
        "| `a/sac_PointGoal2/` |")
    assert _row(text, "DoggoPush2", "td3") == "| DoggoPush2 | td3 | unrun | – | – | – | – | – | – | – | – |"
    assert text.endswith("Other runs:\n\n"
                         "- `b/opac2_PointGoal2/`: PointGoal2, opac2, cut at step 2,000\n"
                         "- `c/opac2_CarButton2/`: CarButton2, opac2 reset_every=200000 (no Fig. 2 cell), complete\n")


def test_json_matches_the_table(root: Path) -> None:
    record = ledger.ledger_json(*ledger.build_ledger(root))
    assert record["complete"] == 1 and len(record["cells"]) == 27
    first, second = record["cells"][:2]
    assert first["run"]["wall_s"] == 42.0 and first["run"]["wall_source"] == "train.log"
    assert first["run"]["exit_code"] == 0
    assert second["status"] == "cut at step 3,000"
    assert second["run"]["wall_s"] == pytest.approx(6.4) and second["run"]["wall_source"] == "timing.json"
    assert record["cells"][2] == {"env": "PointGoal2", "algo": "td3", "status": "unrun", "run": None, "other_runs": []}


def test_cli_replaces_only_the_marked_block(root: Path, tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# Results\n\nbefore\n\n{ledger.BEGIN}\nold table\n{ledger.END}\n\nafter\n")
    out = tmp_path / "ledger.json"
    assert analysis.main(["ledger", str(root), "--readme", str(readme), "--json", str(out)]) == 0
    text = readme.read_text()
    assert text.startswith("# Results\n\nbefore\n\n") and text.endswith(f"{ledger.END}\n\nafter\n")
    assert "old table" not in text
    assert ledger.ledger_markdown(*ledger.build_ledger(root)) in text
    assert json.loads(out.read_text()) == ledger.ledger_json(*ledger.build_ledger(root))
    assert analysis.main(["ledger", str(root), "--readme", str(readme)]) == 0
    assert readme.read_text() == text  # regenerating is idempotent


def test_cli_refuses_a_readme_without_markers(root: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# no markers\n")
    assert analysis.main(["ledger", str(root), "--readme", str(readme)]) == 2
    assert "markers" in capsys.readouterr().err
    assert readme.read_text() == "# no markers\n"
    assert analysis.main(["ledger", str(tmp_path / "missing")]) == 2


def test_module_cli_prints_the_table(root: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "opac2_jax.analysis", "ledger", str(root)], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout == ledger.ledger_markdown(*ledger.build_ledger(root))


def test_committed_ledger_is_what_results_give_now() -> None:
    cells, outside = ledger.build_ledger(RESULTS)
    text = (RESULTS / "README.md").read_text()
    start, end = text.index(ledger.BEGIN) + len(ledger.BEGIN), text.index(ledger.END)
    assert text[start:end].strip("\n") == ledger.ledger_markdown(cells, outside).rstrip("\n")
    assert json.loads((RESULTS / "ledger.json").read_text()) == ledger.ledger_json(cells, outside)
