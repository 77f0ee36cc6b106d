"""sweeps/estimate.py: measured, derived and unpriced runs on a small synthetic results tree whose
answers are worked out by hand, and the repository's own figures pricing sweeps/main.toml."""

from __future__ import annotations

import json
import pathlib

import pytest

from sweeps import estimate
from sweeps import run as sweep

ROOT = pathlib.Path(__file__).resolve().parents[2]


def write(path: pathlib.Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)


@pytest.fixture
def results(tmp_path: pathlib.Path) -> pathlib.Path:
    """Updates of opac2 on an H200: 100 µs for 1 member, 400 for 4. PointGoal2 under Warp: 10 ms per
    step at 8 envs, 40 ms at 128. One training run at 8 envs x 4 members: 1,000 iterations in 29 s,
    2 evaluations in 24 s, compiled in 30 s."""
    root = tmp_path / "results"
    rows = [{"label": "main", "precision": "highest", "algo": "opac2", "members": m, "us_per_update": us}
            for m, us in ((1, 100.0), (4, 400.0))]
    write(root / "trainer" / "update_profile_h200.json",
          {"device_kind": "NVIDIA H200", "configs": [{"xla_flags": "", "rows": rows}]})
    sims = [{"env": "PointGoal2", "preset": "default", "impl": "warp", "num_envs": n, "agent_steps_per_s": n / t,
             "finite": True, "date": "2026-12-20"} for n, t in ((8, 0.01), (128, 0.04))]
    write(root / "envs" / "engines_gpu.json", {"device_kind": "NVIDIA H200", "rows": sims})
    run = root / "PointGoal2" / "opac2"
    write(run / "timing.json", {"compile_s": 30.0, "train_s": 29.0, "eval_s": 24.0, "steps": 8000,
                                "env_steps_per_s": 8000 / 29.0, "device": "cuda:0"})
    write(run / "config.json", {
        "algo": "opac2", "env": "PointGoal2", "physics": {"impl": "warp"}, "members": [{}] * 4,
        "matmul_precision": "highest", "device": "cuda:0", "versions": {"mujoco-mjx": "4.2.0"},
        "train_config": {"num_envs": 8, "num_seeds": 4, "utd": 1, "eval_episodes": 1, "variant": "default",
                         "entropy": "bonus", "num_q": None}})
    write(run / "card.txt", "NVIDIA H200\n")
    write(run / "members" / "0" / "eval.jsonl", '{"step": 4000}\n{"step": 8000}\n')
    return root


def price(model: estimate.Model, **settings: object) -> estimate.Estimate:
    return model.price(estimate.plan({"algo": "opac2", "env": "PointGoal2", **settings}, "H200", "warp"))


def test_fitted_factors(results):
    # model per iteration: 8 x 400 µs + sim(32 envs) = sqrt(0.01 x 0.04) s (log-log) = 23.2 ms; measured 29 ms.
    model = estimate.Model.fit(estimate.load(results, None))
    assert model.loop == pytest.approx(29.0 / 23.2)
    assert model.evaluation == pytest.approx(12.0 / (1000 * 0.01))  # 12 s per evaluation at 8 envs (10 ms a step)
    assert model.compile == 30.0


def test_measured_path(results):
    """The training run's own shape: 8,000 steps at 8 / 0.029 env-steps/s, its 12 s evaluations and 30 s compile."""
    e = price(estimate.Model.fit(estimate.load(results, None)), num_seeds=4, num_envs=8, total_steps=8000,
              eval_every=4000, eval_episodes=1)
    assert (e.basis, e.seconds) == ("measured", pytest.approx(29.0 + 2 * 12.0 + 30.0))


def test_results_tree_beats_the_table(results, tmp_path):
    table = tmp_path / "rates.json"
    shape = {"algo": "opac2", "env": "PointGoal2", "engine": "warp", "device": "H200", "num_envs": 8, "members": 4}
    write(table, {"rates": [{**shape, "env_steps_per_s": 1.0}]})
    e = price(estimate.Model.fit(estimate.load(results, table)), num_seeds=4, num_envs=8, total_steps=8000,
              eval_every=4000, eval_episodes=1)
    assert e.seconds == pytest.approx(83.0)


def test_derived_path(results):
    """2 members x 16 envs: 16 x 200 µs (log-log between 1 and 4 members) + sim(32 envs) 20 ms = 23.2 ms, times
    29 / 23.2 for 1,000 iterations = 29 s; 2 evaluations at 8 envs, 1.2 x 1000 x 10 ms each = 24 s; 30 s compile."""
    e = price(estimate.Model.fit(estimate.load(results, None)), num_seeds=2, num_envs=16, total_steps=16000,
              eval_every=8000, eval_episodes=2)
    assert (e.basis, e.seconds, e.why) == ("derived", pytest.approx(29.0 + 24.0 + 30.0), "")


def test_derived_far_outside_the_measured_sizes_is_an_upper_bound(results):
    e = price(estimate.Model.fit(estimate.load(results, None)), num_seeds=4, num_envs=256, total_steps=2560,
              eval_every=0)
    assert e.basis == "derived" and e.why.startswith("upper bound: PointGoal2 warp sim measured at 8, 128 envs")


def test_interpolate_outside_the_measured_sizes():
    points = [(10, 1.0), (1000, 4.0)]
    assert estimate.interpolate(points, 100) == pytest.approx(2.0)
    assert estimate.interpolate(points, 1) == 1.0  # below: the smallest size's step time
    assert estimate.interpolate(points, 4000) == pytest.approx(16.0)  # above: the largest size's rate


def test_unpriced_path(results):
    model = estimate.Model.fit(estimate.load(results, None))
    assert price(model, env="DoggoPush2") == estimate.Estimate(None, "n/a", "no warp sim figure for DoggoPush2 on H200")
    assert price(model, algo="sac").why == "no update figure for sac on H200 at highest"


def test_legacy_table_prices_any_engine_and_card(results, tmp_path):
    table = tmp_path / "old.json"
    write(table, {"_source": "mine", "opac2": {"CarGoal2": 500}})
    e = price(estimate.Model.fit(estimate.load(results, table)), env="CarGoal2", total_steps=6400, eval_every=0)
    assert (e.basis, e.seconds) == ("measured", pytest.approx(6400 / 500 + 30.0))  # 100 iterations of 64 envs


def test_total_line_counts(results):
    model = estimate.Model.fit(estimate.load(results, None))
    rows = [("a", "new", price(model, num_seeds=4, num_envs=8, total_steps=8000, eval_every=4000, eval_episodes=1)),
            ("b", "new", price(model, num_seeds=2, num_envs=16, total_steps=16000, eval_every=8000, eval_episodes=2)),
            ("c", "done", price(model, env="DoggoPush2"))]
    lines = estimate.report("t", rows, "H200", "warp")
    assert lines[2].split() == ["0.02", "measured", "new", "a"]
    assert lines[4].split()[:4] == ["n/a", "n/a", "done", "c"]
    assert lines[-1] == ("3 runs, estimated device time 0.0 h on one H200, warp engine: 1 measured, 1 derived; "
                         "1 not priced, left out of the total")


def test_recorded_pointgoal2_runs_ran_the_jax_engine_on_an_h200():
    run = estimate.read_training_run(ROOT / "results" / "PointGoal2" / "sac")
    assert (run.shape.engine, run.shape.device, run.shape.num_envs, run.shape.members) == ("jax", "H200", 256, 5)


def test_main_sweep_with_the_repositorys_figures(capsys, tmp_path):
    """Warp on an H200 (the defaults): every run is priced but the Doggo's Button2 and Push2, which have no
    Warp figure; the throughput model prices the 27 runs alone (675M member-env-steps at 6,600/s: 28.4 h)
    and packed into 6 programs (3 of 30 members at 119.6 µs per member-env-step, 3 of 15 at 129.1: 23.0 h)."""
    assert sweep.main([str(ROOT / "sweeps" / "main.toml"), "--dry-run", "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    end = next(i for i, line in enumerate(lines) if line.startswith("27 runs"))
    unpriced = sorted(line.split()[3] for line in lines[2:end] if line.split()[1] == "n/a")
    assert unpriced == sorted(f"{a}/{e}" for a in ("opac2", "sac", "td3") for e in ("DoggoButton2", "DoggoPush2"))
    assert "on one H200, warp engine: 0 measured, 21 derived" in lines[end] \
        and lines[end].endswith("6 not priced, left out of the total")
    assert lines[-1] == ("unpacked: 27 programs, 675,000,000 member-env-steps, 28.4 GPU-hours; packed: 6 programs, "
                         "675,000,000 member-env-steps, 23.0 GPU-hours (0.81x); on one H200")


# --------------------------------------------------------------------------- the throughput model of programs
def test_throughput_figures_are_the_measured_ones():
    """6,600 member-env-steps/s: the PointPush2 runs' 5 members x steps over their wall; the updates: the profiles' rows."""
    for algo in ("opac2", "sac"):
        run = ROOT / "results" / "PointPush2" / algo
        wall = float((run / "train.log").read_text().split("exit 0 wall_s")[-1].split()[0])
        rate = 5 * json.loads((run / "timing.json").read_text())["steps"] / wall
        assert rate == pytest.approx(estimate.WALL_RATE_5, rel=0.01)
    rows = [json.loads(line) for line in (ROOT / "results" / "trainer" / "update_members_h100.jsonl").read_text().splitlines()]
    assert {r["members"]: r["us_per_update"] for r in rows if r["algo"] == "opac2"} == estimate.UPDATE_US_H100
    profile = json.loads((ROOT / "results" / "trainer" / "update_profile_h200.json").read_text())
    (row,) = [r for r in profile["configs"][0]["rows"] if (r["label"], r["algo"], r["members"]) == ("main", "opac2", 5)]
    assert round(row["us_per_update"], 1) == estimate.UPDATE_5_US


def test_member_cost_by_hand():
    """5 members: the measured 1/6,600 s. 20: the update share (292.1 / 5 µs) times 660.68 / 304.36 / 4."""
    update_5 = 292.1e-6 / 5
    assert estimate.member_step_s(5) == pytest.approx(1 / 6600)
    assert estimate.member_step_s(20) == pytest.approx(1 / 6600 - update_5 + update_5 * 660.68 / 304.36 / 4)
    assert estimate.member_step_s(5, utd=2) == pytest.approx(1 / 6600 + update_5)


def test_dry_run_prices_a_small_sweeps_programs(capsys, tmp_path):
    """PointGoal2 and CarGoal2 pack (10 members x 1M steps at 136.14 µs per member-env-step: 1,361 s), DoggoGoal2
    alone (5 x 1M at 151.52 µs: 758 s); alone all three cost 2,273 s."""
    f = tmp_path / "small.toml"
    f.write_text('name = "small"\nfigure = "test"\n[defaults]\nnum_seeds = 5\ntotal_steps = 1_000_000\n'
                 '[grid]\nenv = ["PointGoal2", "CarGoal2", "DoggoGoal2"]\nalgo = ["opac2"]\n')
    assert sweep.main([str(f), "--dry-run", "--out", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    start = lines.index("programs (one train.py each), priced by the throughput model:")
    assert lines[start + 1].split() == ["member-env-steps", "members", "GPU-hours", "status", "program"]
    assert [line.split() for line in lines[start + 2:start + 4]] == [
        ["10,000,000", "10", "0.38", "new", "opac2/{PointGoal2,CarGoal2}"], ["5,000,000", "5", "0.21", "new", "opac2/DoggoGoal2"]]
    assert lines[start + 4].startswith("throughput model (sweeps/estimate.py), for one H200: 6,600 member-env-steps/s")
    assert lines[-1] == ("unpacked: 3 programs, 15,000,000 member-env-steps, 0.6 GPU-hours; packed: 2 programs, "
                         "15,000,000 member-env-steps, 0.6 GPU-hours (0.93x); on one H200")
    assert sweep.main([str(f), "--dry-run", "--out", str(tmp_path), "--no-pack"]) == 0
    lines = capsys.readouterr().out.splitlines()
    start = lines.index("programs (one train.py each), priced by the throughput model:")
    assert [line.split()[:3] + line.split()[4:] for line in lines[start + 2:start + 5]] == [
        ["5,000,000", "5", "0.21", f"opac2/{e}"] for e in ("PointGoal2", "CarGoal2", "DoggoGoal2")]
