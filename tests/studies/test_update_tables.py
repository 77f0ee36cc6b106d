"""The update's tables for docs/performance.md, from the H100 profile in results/ and from files
derived from it whose answer is known."""

import json
import pathlib

import pytest

from studies.trainer import update_tables

ROOT = pathlib.Path(__file__).resolve().parents[2]
H100 = ROOT / "results/trainer/update_members_h100_f86e91f.json"
CPU = ROOT / "results/trainer/update_steps_cpu.json"


def _row_line(table: str, *cells: str) -> str:
    lines = [line for line in table.splitlines() if all(f"| {c} |" in line for c in cells)]
    assert len(lines) == 1, (cells, table)
    return lines[0]


def test_timing_table_gives_each_row_against_opac2s_targets():
    rows = update_tables.load([H100])
    table = update_tables.timing_table(rows)
    assert "313.9" in _row_line(table, "opac2", "5", "highest") and "150: not met" in _row_line(table, "opac2", "5", "highest")
    assert "600: not met" in _row_line(table, "opac2", "80", "tf32")
    assert "| — |" in _row_line(table, "opac2", "10", "tf32")  # no target at 10 members
    assert len(table.splitlines()) == 2 + len(rows) and "| main |" in _row_line(table, "opac2", "5", "highest")


def test_flags_table_compares_each_setting_with_the_defaults_of_the_same_card(tmp_path):
    data = json.loads(H100.read_text())
    data["xla_flags"] = "--xla_gpu_enable_triton_gemm=false"
    for row in data["rows"]:
        row["us_per_update"] = row["us_per_update"] / 2
    other = tmp_path / "update_flags_0.json"
    other.write_text(json.dumps(data))
    rows = update_tables.load([H100, other])
    table = update_tables.flags_table(rows)
    line = _row_line(table, "opac2", "80", "highest")
    assert "`--xla_gpu_enable_triton_gemm=false`" in line and "| 2.00x |" in line and "1,888.2" in line
    # The flags job's own defaults (its label names XLA_FLAGS) are the baseline over another job's.
    own = json.loads(H100.read_text())
    for row in own["rows"]:
        row["label"], row["us_per_update"] = "XLA_FLAGS=", row["us_per_update"] / 4
    (tmp_path / "update_flags_base.json").write_text(json.dumps(own))
    rows = update_tables.load([H100, tmp_path / "update_flags_base.json", other])
    assert "| 0.50x |" in _row_line(update_tables.flags_table(rows), "opac2", "80", "highest")
    assert "triton" not in update_tables.timing_table(rows)  # the timing table is the defaults' alone


def test_files_of_different_cards_are_refused():
    with pytest.raises(ValueError, match="different cards"):
        update_tables.load([H100, CPU])


def test_steps_table_gives_time_and_launches_by_step():
    row = {"algo": "sac", "members": 5, "precision": "highest", "us_per_update": 300.0, "xla_flags": "XLA's defaults",
           "launches_by_step": {"Q": 20, "pi": 18, "other": 4},
           "trace": {"us_by_step": {"Q": 120.5, "pi": 90.0, "unmatched": 40.0}, "busy_us_per_update": 250.5}}
    line = _row_line(update_tables.steps_table([row]), "sac", "5", "highest")
    assert "| 120.5 (20) | — | 90.0 (18) |" in line  # Q, V (SAC has none), pi
    assert "| — (4) |" in line and "| 40.0 |" not in line and "40.0 (0)" in line and line.endswith("| 250.5 |")
