"""The throughput summary on run folders whose answer is known: member env-steps/s over the whole wall,
packed processes' members added up, the projection to 1M steps, and failed or skipped runs said."""

from __future__ import annotations

import json
import pathlib

import pytest

from studies.trainer import throughput_summary as ts


def _process(arm: pathlib.Path, label: str, envs: dict[str, str], *, members: int = 5, steps: int = 50_000,
             wall_ms: int = 100_000, timing: dict | None = None, rc: int = 0, rates=(900.0, 1000.0, 1000.0, 1100.0),
             evaluations: int = 1, asked: int = 50_000) -> None:
    """A launcher record and the folders of one train.py process: `envs` maps a run folder (relative to
    the arm) to its env."""
    arm.mkdir(parents=True, exist_ok=True)
    command = f"python3 train.py --total-steps {asked} --out {label}"
    (arm / f"{label}.run.json").write_text(json.dumps({"label": label, "rc": rc, "wall_ms": wall_ms, "command": command}))
    for sub, env in envs.items():
        d = arm / sub
        (d / "members" / "0").mkdir(parents=True)
        config = {"env": env, "engine": "warp", "matmul_precision": "TF32_TF32_F32",
                  "members": [{"index": k} for k in range(members)],
                  "train_config": {"num_envs": 256, "eval_every": 100_000}}
        (d / "config.json").write_text(json.dumps(config))
        if timing is not None:
            (d / "timing.json").write_text(json.dumps({"steps": steps, "device": "cuda:0", **timing}))
        (d / "members" / "0" / "metrics.jsonl").write_text(
            "".join(json.dumps({"step": 10_000 * (i + 1), "perf/env_steps_per_s": r}) + "\n" for i, r in enumerate(rates)))
        (d / "members" / "0" / "eval.jsonl").write_text("".join('{"step": 1}\n' for _ in range(evaluations)))


TIMING = {"compile_s": 40.0, "train_s": 45.0, "eval_s": 10.0}


def test_serial_and_packed_over_their_whole_wall(tmp_path):
    serial = tmp_path / "serial_tf32"
    for env in ("PointGoal2", "PointButton2", "PointPush2"):
        _process(serial, env, {env: env}, timing=TIMING)
    packed = tmp_path / "packed_tf32"  # one process, one run folder per task under its --out
    _process(packed, "packed", {f"packed/{e}": e for e in ("PointGoal2", "PointButton2", "PointPush2")},
             wall_ms=150_000, timing={"compile_s": 50.0, "train_s": 80.0, "eval_s": 12.0})
    out = ts.summarize(tmp_path)
    s, p = out["arms"]["serial_tf32"], out["arms"]["packed_tf32"]
    assert s["complete"] and p["complete"] and (s["mode"], s["precision"]) == ("serial", "tf32")
    assert s["measured"]["wall_s"] == 300.0 and s["measured"]["member_env_steps"] == 3 * 5 * 50_000
    assert s["measured"]["member_env_steps_per_s"] == pytest.approx(750_000 / 300)
    assert s["measured"]["compile_s"] == 120.0 and s["measured"]["compile_share"] == pytest.approx(0.4)
    assert p["processes"][0]["members"] == 15 and p["processes"][0]["envs"] == ["PointButton2", "PointGoal2",
                                                                                  "PointPush2"]
    assert p["measured"]["member_env_steps_per_s"] == pytest.approx(750_000 / 150)
    assert p["processes"][0]["other_s"] == pytest.approx(150 - 50 - 80 - 12)
    assert out["ratios"]["packed_tf32/serial_tf32"]["measured"] == pytest.approx(2.0)
    assert out["budget_steps_per_member"] == [50_000] and "short of 1,000,000" in out["note"]


def test_the_projection_to_a_full_run():
    process = {"steps_per_member": 50_000, "steady_env_steps_per_s": 1000.0, "train_s": 45.0, "eval_s": 10.0,
               "evaluations": 1, "eval_every": 100_000, "compile_s": 40.0, "other_s": 5.0, "members": 5}
    got = ts.project(process, 1_000_000)
    # the same start-up and compile, 1M steps at the steady 1,000/s, ten evaluations of 10 s
    assert got == {"wall_s": 5 + 40 + 1000 + 100, "compile_s": 40.0, "train_s": 1000.0, "eval_s": 100.0,
                   "other_s": 5.0, "member_env_steps": 5_000_000}
    assert ts.project({**process, "steady_env_steps_per_s": None}, 50_000)["train_s"] == pytest.approx(45.0)


def test_the_steady_rate_leaves_out_the_first_record(tmp_path):
    _process(tmp_path / "serial_highest", "PointGoal2", {"PointGoal2": "PointGoal2"}, timing=TIMING,
             rates=(10.0, 1000.0, 1200.0))
    assert ts.steady_rate(tmp_path / "serial_highest" / "PointGoal2") == 1100.0


def test_failed_processes_leave_their_arm_incomplete(tmp_path):
    arm = tmp_path / "packed_highest"
    _process(arm, "packed", {"packed": "PointGoal2"}, rc=2, timing=None)  # e.g. a train.py without packing
    serial = tmp_path / "serial_highest"
    _process(serial, "PointGoal2", {"PointGoal2": "PointGoal2"}, timing=TIMING)
    _process(serial, "PointButton2", {"PointButton2": "PointButton2"}, rc=143, timing=None)
    (tmp_path / "skipped.jsonl").write_text('{"arm": "serial_tf32", "label": "PointGoal2", "left_s": 12}\n')
    out = ts.summarize(tmp_path)
    packed = out["arms"]["packed_highest"]
    assert not packed["complete"] and "measured" not in packed
    assert packed["processes"][0]["error"] == "exit 2, no timing.json"
    serial = out["arms"]["serial_highest"]
    assert not serial["complete"] and serial["measured"]["members"] == 5
    assert out["ratios"] == {} and out["skipped"] == [{"arm": "serial_tf32", "label": "PointGoal2", "left_s": 12}]


def test_the_cli_writes_the_json(tmp_path, capsys):
    runs = tmp_path / "runs"
    _process(runs / "serial_tf32", "PointGoal2", {"PointGoal2": "PointGoal2"}, timing=TIMING)
    assert ts.main(["collect", str(runs), "--out", str(tmp_path / "t.json")]) == 0
    assert json.loads((tmp_path / "t.json").read_text())["arms"]["serial_tf32"]["measured"]["members"] == 5
    assert "serial_tf32: 5 members, 100 s wall" in capsys.readouterr().out
    assert ts.main(["collect", str(tmp_path / "none"), "--out", str(tmp_path / "u.json")]) == 2


def test_a_process_stopped_at_the_deadline_says_so(tmp_path):
    arm = tmp_path / "serial_tf32"
    _process(arm, "PointGoal2", {"PointGoal2": "PointGoal2"}, timing=TIMING, steps=30_000)
    _process(arm, "PointPush2", {"PointPush2": "PointPush2"}, timing=TIMING)
    cut = {p["label"]: p["cut_short"] for p in ts.summarize(tmp_path)["arms"]["serial_tf32"]["processes"]}
    assert cut == {"PointGoal2": True, "PointPush2": False}


def test_the_update_rows_come_along(tmp_path):
    doc = {"device_kind": "NVIDIA H100", "rows": [
        {"algo": "opac2", "precision": "tf32", "members": 20, "us_per_update": 500.0, "dot_rel_err": 3e-4},
        {"algo": "opac2", "precision": "tf32", "members": 40, "error": "ValueError: no"}],
        "skipped": [{"algo": "opac2", "members": 160, "precision": "bf16"}]}
    (tmp_path / "u.json").write_text(json.dumps(doc))
    got = ts.updates(tmp_path / "u.json")
    assert got["rows"][0]["member_updates_per_s"] == pytest.approx(20 * 1e6 / 500)
    assert got["rows"][1]["member_updates_per_s"] is None and got["skipped"] == doc["skipped"]
    assert ts.updates(tmp_path / "missing.json") is None


def test_the_table_of_a_job(tmp_path):
    runs = tmp_path / "runs"
    for env in ("PointGoal2", "PointButton2", "PointPush2"):
        _process(runs / "serial_tf32", env, {env: env}, timing=TIMING)
    _process(runs / "packed_tf32", "packed", {f"packed/{e}": e for e in ("PointGoal2", "PointButton2", "PointPush2")},
             wall_ms=150_000, timing={"compile_s": 50.0, "train_s": 80.0, "eval_s": 12.0})
    (runs / "card.txt").write_text("NVIDIA H100 80GB HBM3, 580.1\n")
    (runs / "skipped.jsonl").write_text('{"arm": "serial_highest", "label": "PointGoal2", "left_s": 40}\n')
    updates = {"device_kind": "NVIDIA H100 80GB HBM3", "rows": [
        {"algo": "opac2", "precision": "tf32", "members": 5, "us_per_update": 200.0},
        {"algo": "opac2", "precision": "highest", "members": 5, "us_per_update": 300.0},
        {"algo": "opac2", "precision": "bf16", "members": 160, "error": "RuntimeError: out of memory"}],
        "skipped": [{"algo": "opac2", "members": 160, "precision": "highest"}]}
    (tmp_path / "u.json").write_text(json.dumps(updates))
    assert ts.main(["collect", str(runs), "--updates", str(tmp_path / "u.json"), "--out", str(tmp_path / "t.json")]) == 0
    assert ts.main(["table", str(tmp_path / "t.json"), "--out", str(tmp_path / "t.md")]) == 0
    lines = (tmp_path / "t.md").read_text().splitlines()
    assert lines[0] == "# Throughput on NVIDIA H100 80GB HBM3, 580.1"
    rows = [line for line in lines if line.startswith("| 5 |")]
    assert rows == ["| 5 | highest | 300.0 | 16,667 | 1.00x |", "| 5 | tf32 | 200.0 | 25,000 | 1.50x |"]
    assert "| 160 | bf16 | RuntimeError: out of memory | | |" in lines and "Left out by the time budget: 160 members." in lines
    # 15 members x 50,000 steps over 300 s of three processes' walls, and over 150 s of one
    assert "| serial_tf32 | 15 | 50,000 | 300 | 120 | 135 | 30 | 15 | 2,500 |" in "\n".join(lines)
    assert "| packed_tf32 | 15 | 50,000 | 150 | 50 | 80 | 12 | 8 | 5,000 |" in "\n".join(lines)
    assert "| packed_tf32/serial_tf32 | 2.00 |" in "\n".join(lines)
    assert "- serial_highest PointGoal2: not started, 40 s of the job left" in lines
    assert any(line.startswith("- the runs stopped at 50,000 env steps per member") for line in lines)
    (tmp_path / "bad.json").write_text("{}")
    assert ts.main(["table", str(tmp_path / "bad.json"), "--out", str(tmp_path / "b.md")]) == 2
