"""sweeps/: every figure's file expands and dry-runs; a two-run micro sweep runs end to end and analyses."""

from __future__ import annotations

import pathlib

import pytest

from sweeps import run as sweep
from sweeps.programs import groups
from tests.train._util import TOY_GROUP

ROOT = pathlib.Path(__file__).resolve().parents[2]
pytestmark = TOY_GROUP

FILES = sorted((ROOT / "sweeps").glob("*.toml"))


def test_every_figure_has_a_sweep():
    figures = " ".join(sweep.load(f)[0]["figure"] for f in FILES)
    for fig in ("Fig. 1", "Fig. 2", "Fig. 3", "Fig. 4", "Fig. 5", "Fig. 6", "Fig. 7", "Fig. 8"):
        assert fig in figures


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.stem)
def test_dry_run(path, capsys, tmp_path):
    doc, runs = sweep.load(path)
    assert runs and len({r.name for r in runs}) == len(runs)
    assert sweep.main([str(path), "--dry-run", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert f"{len(runs)} runs" in out and doc["figure"] in out


def test_main_sweep_is_the_papers_grid():
    _, runs = sweep.load(ROOT / "sweeps" / "main.toml")
    assert len(runs) == 27 and all(r.settings["num_seeds"] == 5 and r.settings["total_steps"] == 5_000_000 for r in runs)


def test_shards_partition_the_runs():
    _, runs = sweep.load(ROOT / "sweeps" / "main.toml")
    parts = [sweep.shard(runs, f"{i}/4") for i in range(4)]
    assert sorted(r.name for p in parts for r in p) == sorted(r.name for r in runs)
    with pytest.raises(sweep.SweepError):
        sweep.shard(runs, "4/4")


def test_shards_partition_the_programs_or_under_no_pack_the_runs():
    _, runs = sweep.load(ROOT / "sweeps" / "main.toml")
    all_groups = groups(runs)
    packed = [sweep.owned(all_groups, f"{i}/4", pack=True) for i in range(4)]
    assert sorted(n for p in packed for n in p) == sorted(g.name for g in all_groups) and len(all_groups) == 6
    alone = [sweep.owned(all_groups, f"{i}/4", pack=False) for i in range(4)]
    assert sorted(n for p in alone for n in p) == sorted(r.name for r in runs)


def test_the_compile_cache_goes_to_every_run_and_not_in_the_file(tmp_path, monkeypatch):
    f = tmp_path / "two.toml"
    f.write_text('name = "two"\nfigure = "test"\n[defaults]\nenv = "ToyPointGoal"\n[grid]\nalgo = ["opac2", "sac"]\n')
    commands = []
    monkeypatch.setattr(sweep.subprocess, "call", lambda cmd: commands.append(cmd) or 0)
    assert sweep.main([str(f), "--out", str(tmp_path / "runs"), "--compile-cache", str(tmp_path / "xla")]) == 0
    assert len(commands) == 2 and all(c[-2:] == ["--compile-cache", str(tmp_path / "xla")] for c in commands)
    (tmp_path / "bad.toml").write_text(f.read_text().replace('[grid]', 'compile_cache = "off"\n[grid]'))
    with pytest.raises(sweep.SweepError, match="'compile_cache' is the machine's, not the sweep's"):
        sweep.load(tmp_path / "bad.toml")


def test_micro_sweep_end_to_end(tmp_path, capsys):
    """Two toy runs through train.py child processes; their sizes are the other toy tests' (TOY, two
    seeds), so the children load those programs from the compilation cache."""
    f = tmp_path / "micro.toml"
    f.write_text(
        'name = "micro"\nfigure = "test"\n'
        '[defaults]\nenv = "ToyPointGoal"\nnum_envs = 5\ntotal_steps = 500\nchunk_steps = 250\ninitial_steps = 200\n'
        'update_after = 400\neval_every = 250\neval_episodes = 2\nbatch_size = 64\nbuffer_size = 5000\n'
        'val_buffer_size = 500\ncheckpoint_every = 250\nnum_seeds = 2\n'
        '[grid]\nalgo = ["opac2", "td3"]\n')
    out = tmp_path / "runs"
    assert sweep.main([str(f), "--out", str(out), "--extra=--no-progress"]) == 0
    for algo in ("opac2", "td3"):
        assert (out / "micro" / algo / "members" / "1" / "eval.jsonl").exists()
    capsys.readouterr()
    assert sweep.main([str(f), "--out", str(out)]) == 0  # everything done: nothing reruns
    assert capsys.readouterr().out.count("skip (done)") == 2
    assert sweep.main([str(f), "--out", str(out), "--analyze"]) == 0
    fig = out / "micro" / "_figure"
    assert (fig / "per_env.md").exists() and (fig / "curves_reward.png").stat().st_size > 0
