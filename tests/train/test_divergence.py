"""The NaN/Inf guard: a diverging member is named, frozen at its last finite state and checkpointed."""

from __future__ import annotations

import math

from tests.train._util import TOY, TOY_GROUP, assert_records_close, records, run_train

pytestmark = TOY_GROUP


def test_nan_member_stops_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    rc = run_train("--algo", "opac2", *TOY, "--total-steps", "1000", "--lr", "1e-3,1e38", "--out", str(out))
    assert rc == 3
    err = capsys.readouterr().err
    assert "member 1" in err and "lr=1e+38" in err and "non-finite" in err
    assert any(p.name.isdigit() for p in (out / "checkpoints").iterdir())


def test_drop_diverged_keeps_the_healthy_member(tmp_path):
    args = ["--algo", "opac2", *TOY, "--total-steps", "500"]
    assert run_train(*args, "--lr", "1e-3,1e38", "--drop-diverged", "--out", str(tmp_path / "both")) == 0
    assert run_train(*args, "--lr", "1e-3", "--out", str(tmp_path / "alone")) == 0
    healthy = records(tmp_path / "both", 0)
    assert_records_close(healthy, records(tmp_path / "alone", 0))
    assert_records_close(records(tmp_path / "both", 0, "eval"), records(tmp_path / "alone", 0, "eval"))
    sick = records(tmp_path / "both", 1)
    assert sick[-1]["diverged"] == 1.0
    assert all(r["diverged"] == 0.0 for r in healthy)
    assert not any(v is not None and isinstance(v, float) and math.isnan(v) for v in healthy[-1].values())
