"""Every numeric option has a domain, declared with it; a value outside is refused in one line
naming the flag, the value and the domain, with exit code 2 and nothing written.

The table is built from the option definitions (TrainConfig, each learner's HParams and Config,
envs_mjx.Physics), so an option added without a domain fails here."""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import subprocess
import sys

import pytest

import train
from envs_mjx.physics import Physics
from opac2_jax import allowed_values as domains
from opac2_jax.algos import ALGORITHMS
from opac2_jax.run.flags import HPARAM_FLAGS, ConfigError, TrainConfig, flag, hparam_domain_text
from sweeps.run import SweepError, load

ROOT = pathlib.Path(__file__).resolve().parents[2]
# Cross-option checks (batch <= buffer, num_envs <= buffer and chunk) that a boundary value alone would trip.
LENIENT = ["--num-envs", "1", "--batch-size", "1"]


def _probes(text: str, integer: bool) -> tuple[object, object]:
    """(a value just outside the domain, a boundary value inside it), from its first alternative."""
    part = domains._parse(text)[0]
    step = (lambda x, d: x + d) if integer else (lambda x, d: math.nextafter(x, d * math.inf))
    if isinstance(part, frozenset):
        numbers = [v for v in part if isinstance(v, (int, float))]
        inside = min(numbers) if numbers else sorted(part)[0]
        outside = max(numbers) + 1 if numbers else "bogus"
    elif math.isfinite(part.lo):
        lo = int(part.lo) if integer else part.lo
        inside, outside = (lo, step(lo, -1)) if part.lo_closed else (step(lo, 1), lo)
    elif math.isfinite(part.hi):
        hi = int(part.hi) if integer else part.hi
        inside, outside = (hi, step(hi, 1)) if part.hi_closed else (step(hi, -1), hi)
    else:
        inside, outside = -1e300, math.inf
    assert domains.contains(text, inside) and not domains.contains(text, outside), (text, inside, outside)
    return outside, inside


def _numeric(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls) if domains.is_numeric(cls, f.name)]


def _rows() -> list[tuple[str, list[str], object, object, str]]:
    """(id, leading args, outside value, boundary value, domain) for every numeric flag of train.py."""
    rows = []
    for name in _numeric(TrainConfig):
        text = domains.domain_of(TrainConfig, name)
        assert text is not None, f"TrainConfig.{name} declares no domain"
        algo = ["--algo", "sac"] if name == "num_q" else []
        outside, inside = _probes(text, domains.value_type(TrainConfig, name) is int)
        rows.append((name, [*algo, flag(name)], outside, inside, text))
    for name in HPARAM_FLAGS:
        algo = next(a for a in ALGORITHMS.values() if name in a.hparam_fields())
        text = hparam_domain_text(name)
        outside, inside = _probes(text, integer=False)
        rows.append((name, ["--algo", algo.name, flag(name)], outside, inside, text))
    for f in dataclasses.fields(Physics):
        if domains.value_type(Physics, f.name) is bool:
            continue
        text = domains.domain_of(Physics, f.name)
        assert text is not None, f"Physics.{f.name} declares no domain"
        outside, inside = _probes(text, domains.value_type(Physics, f.name) is int)
        rows.append((f"physics-{f.name}", ["--env", "PointGoal2", "--physics", f"{f.name}="], outside, inside, text))
    return rows


ROWS = _rows()


def _argv(lead: list[str], value: object) -> list[str]:
    if lead[-1].endswith("="):  # --physics key=value
        return [*lead[:-1], f"{lead[-1]}{value}"]
    return [*lead[:-1], f"{lead[-1]}={value}"]  # "--seed=-1": argparse takes "-5e-324" alone for a flag


@pytest.mark.parametrize("lead,outside,inside,text", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_each_numeric_option_refuses_a_value_outside_its_domain(lead, outside, inside, text):
    with pytest.raises(ConfigError) as err:
        train.check(_argv(lead, outside))
    msg = str(err.value)
    assert "\n" not in msg and text in msg, msg
    shown = lead[-1] + domains._shown(outside) if lead[-1].endswith("=") else f"{lead[-1]} {domains._shown(outside)}"
    assert shown in msg, msg
    train.check(LENIENT + _argv(lead, inside))  # the boundary value is allowed


def test_every_learner_field_declares_a_domain():
    for algo in ALGORITHMS.values():
        for name in [f.name for f in dataclasses.fields(algo.HParams)] + _numeric(algo.Config):
            cls = algo.HParams if name in algo.hparam_fields() else algo.Config
            assert domains.domain_of(cls, name) is not None, f"{algo.name}.{cls.__name__}.{name}"


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_learner_configs_refuse_values_outside_their_domains(algo):
    config = ALGORITHMS[algo].Config
    for name in _numeric(config):
        text = domains.domain_of(config, name)
        integer = domains.value_type(config, name) in (int, tuple)
        outside, inside = _probes(text, integer)
        wrap = (lambda v: (v,)) if domains.value_type(config, name) is tuple else (lambda v: v)
        with pytest.raises(ValueError, match=f"{name} "):
            config(**{name: wrap(outside)})
        config(**{name: wrap(inside)})


def test_domain_notation():
    assert domains.contains("[0, 1)", 0) and not domains.contains("[0, 1)", 1)
    assert domains.contains("(-inf, inf) or nan", math.nan) and not domains.contains("(-inf, inf)", math.nan)
    assert not domains.contains("[0, inf)", math.inf) and not domains.contains("[1, inf)", True)
    assert domains.contains("-1 or [1, inf)", -1) and not domains.contains("-1 or [1, inf)", 0)
    assert domains.contains("{newton, cg}", "cg") and not domains.contains("{1, 2}", 3)


def test_comma_lists_are_checked_value_by_value():
    with pytest.raises(ConfigError, match=r"--gamma 1\.5: must be in \[0, 1\)"):
        train.check(["--gamma", "0.9,0.99,1.5"])
    cfg = train.check(["--gamma", "0,0.999", "--beta", "0,0.025"])
    assert len(cfg.members_per_seed()) == 4


def test_target_entropy_nan_means_unset():
    from opac2_jax.run import plan

    cfg = train.check(["--algo", "sac", "--env", "ToyPointGoal", "--target-entropy", "nan,-1"])
    members = plan.resolve(cfg, check_run_dir=False).members
    assert [m.hparams["target_entropy"] for m in members] == [None, -1.0]  # None: -|A| at init


def test_resume_overrides_are_checked(tmp_path):
    for argv, shown in ((["--total-steps", "0"], "--total-steps 0"),
                        (["--first-chunk-timeout", "-1"], "--first-chunk-timeout -1")):
        with pytest.raises(ConfigError, match=shown):
            train.check(["--resume", str(tmp_path / "run"), *argv])


@pytest.mark.parametrize("setting,shown", [('gamma = [0.9, 1.5]', "--gamma 1.5"),
                                           ('physics = ["substeps=0"]', "--physics substeps=0")])
def test_sweep_files_are_checked(tmp_path, setting, shown):
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'name = "s"\nfigure = "f"\n[defaults]\nenv = "PointGoal2"\n[grid]\n{setting}\n')
    with pytest.raises(SweepError, match=shown):
        load(sweep)


@pytest.mark.parametrize("args,shown", [(["--gamma", "1.5"], "--gamma 1.5: must be in [0, 1)"),
                                        (["--physics", "naconmax=0"], "--physics naconmax=0: must be in [1, inf)")])
def test_train_py_exits_2_with_one_line_and_no_directory(tmp_path, args, shown):
    out = tmp_path / "x"
    res = subprocess.run([sys.executable, str(ROOT / "train.py"), "--algo", "opac2", "--env", "PointGoal2", *args,
                          "--out", str(out)], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2, res.stderr[-2000:]
    assert res.stderr.splitlines() == [f"error: {shown}"]
    assert not out.exists() and not list(tmp_path.iterdir())


def test_adjusted_values_are_said_at_start():
    from opac2_jax.run.notes import adjustments

    assert adjustments(TrainConfig()) == []  # the defaults' own rounding is not reported
    notes = adjustments(TrainConfig(checkpoint_every=4000, val_fraction=0.3))
    assert any("--checkpoint-every 4000" in n and "the first at 9,984" in n for n in notes), notes
    assert "--val-fraction 0.3: one iteration in 3 goes to the validation buffer, a fraction of 0.3333" in notes
