"""The run-directory format: the torn-line rule, record files, atomic writes and config checks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from opac2_jax.report import tables
from opac2_jax.run import folder as rundir
from tests.synthetic_runs import make_run


def _lines(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_torn_trailing_line_is_ignored(tmp_path: Path) -> None:
    path = _lines(tmp_path / "m.jsonl", '{"step": 1}\n{"step": 2}\n{"step": 3, "loss/q": 0.')
    assert [r["step"] for r in rundir.read_jsonl(path)] == [1, 2]


def test_text_after_the_last_newline_is_torn_even_if_it_parses(tmp_path: Path) -> None:
    path = _lines(tmp_path / "m.jsonl", '{"step": 1}\n{"step": 2}')
    assert [r["step"] for r in rundir.read_jsonl(path)] == [1]


def test_corrupt_middle_line_is_an_error(tmp_path: Path) -> None:
    path = _lines(tmp_path / "m.jsonl", '{"step": 1}\n{"step": 2, "lo\n{"step": 3}\n')
    with pytest.raises(rundir.RunDirError, match="line 2"):
        rundir.read_jsonl(path)


def test_a_complete_line_that_is_not_an_object_is_an_error(tmp_path: Path) -> None:
    path = _lines(tmp_path / "m.jsonl", '{"step": 1}\n[1, 2]\n')
    with pytest.raises(rundir.RunDirError, match="line 2"):
        rundir.read_jsonl(path)


def test_blank_lines_nan_and_a_missing_file(tmp_path: Path) -> None:
    path = _lines(tmp_path / "m.jsonl", '{"step": 1, "x": NaN}\n\n{"step": 2, "x": 1.5}\n')
    records = rundir.read_jsonl(path)
    assert [r["step"] for r in records] == [1, 2] and records[0]["x"] != records[0]["x"]
    assert rundir.read_jsonl(tmp_path / "absent.jsonl") == []


def test_trim_drops_the_torn_line_and_later_records(tmp_path: Path) -> None:
    records = rundir.RecordFile(tmp_path, "metrics")
    for step in (10, 20, 30):
        records.append({"step": step, "loss": step / 10, "alpha": float("nan")})
    with records.jsonl.open("a") as f:
        f.write('{"step": 40, "lo')
    assert records.trim(20) == 2
    assert rundir.read_jsonl(records.jsonl) == [{"step": 10, "loss": 1.0, "alpha": None},
                                                {"step": 20, "loss": 2.0, "alpha": None}]
    assert records.csv.read_text() == "step,loss,alpha\n10,1.0,\n20,2.0,\n"
    records.append({"step": 30, "loss": 3.0, "alpha": 0.5})  # appends after the trim line up
    assert [r["step"] for r in rundir.read_jsonl(records.jsonl)] == [10, 20, 30]
    assert records.csv.read_text().splitlines()[-1] == "30,3.0,0.5"
    assert not list(tmp_path.glob("*.tmp"))


def test_run_writer_layout_and_owner(tmp_path: Path) -> None:
    writer = rundir.RunWriter(tmp_path, [1, 3], process=2)
    writer.write("train", 5, [{"loss": 1.0}, {"loss": 2.0}])
    writer.write("eval", 5, [{"eval/reward": 0.5}, {"eval/reward": 0.25}])
    writer.close()
    assert sorted(p.name for p in (tmp_path / rundir.MEMBERS).iterdir()) == ["1", "3"]
    member = rundir.member_dir(tmp_path, 3)
    assert json.loads((member / rundir.OWNER).read_text()) == {"process": 2}
    assert rundir.read_records(member, rundir.TRAIN_RECORDS) == [{"step": 5, "loss": 2.0}]
    assert rundir.read_records(member, rundir.EVAL_RECORDS) == [{"step": 5, "eval/reward": 0.25}]


def test_atomic_json_and_timing(tmp_path: Path) -> None:
    rundir.write_timing(tmp_path, {"steps": 7})
    rundir.write_timing(tmp_path, {"steps": 8}, process=1)
    assert rundir.read_timing(tmp_path) == {"steps": 7}
    assert json.loads((tmp_path / "timing.process1.json").read_text()) == {"steps": 8}
    (tmp_path / rundir.TIMING).write_text('{"steps": ')
    assert rundir.read_timing(tmp_path) is None
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("content, reason", [
    (None, "no config.json"),
    ("{", "invalid JSON"),
    ("[]", "expected a JSON object"),
    ('{"algo": "sac", "env": "PointGoal2"}', "missing key(s) members"),
    ('{"algo": "sac", "env": "PointGoal2", "members": []}', "non-empty list"),
])
def test_read_config_says_why(tmp_path: Path, content: str | None, reason: str) -> None:
    if content is not None:
        (tmp_path / rundir.CONFIG).write_text(content)
    with pytest.raises(rundir.RunDirError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        rundir.read_config(tmp_path)


def test_analysis_refuses_a_corrupt_record_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = make_run(tmp_path, "sac", "PointGoal2", seeds=(0,))
    path = run / "members" / "0" / "eval.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:2] + ['{"step": 25\n'] + lines[2:]))
    assert tables.main([str(run), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "line 3" in err[0]
    assert not (tmp_path / "out").exists()

