"""The config printed at the start of a run: every setting once, with the value the run uses."""

from __future__ import annotations

import pathlib

import pytest

from opac2_jax.run import flags as config
from opac2_jax.run import console
from opac2_jax.run import folder as rundir
from opac2_jax.run import build as setup
from opac2_jax.run.flags import HPARAM_FLAGS, TrainConfig, config_to_json


def _record(cfg: TrainConfig, physics: dict | None = None) -> dict:
    _, algo_config, members, _ = setup.build_algorithm(cfg)
    return rundir.config_record(config_to_json(cfg), physics or {}, algo_config, members, devices=1, processes=1,
                                device="cpu", matmul_precision="highest")


@pytest.mark.parametrize("algo", ["opac2", "sac", "td3"])
def test_each_setting_once_and_resolved(algo):
    cfg = TrainConfig(algo=algo, env="PointGoal2", beta="0.05,0.1")
    rows = console.config_rows(_record(cfg), pathlib.Path("runs/here"))
    names = [name for name, _ in rows]
    assert len(names) == len(set(names))
    values = dict(rows)
    assert "None" not in values.values()
    assert not set(HPARAM_FLAGS) & set(names)  # shown as hparam.<name> only
    assert values["hparam.lr"] == "0.0001" and values["hparam.beta"] == "0.05, 0.1"
    assert values["out"] == str(pathlib.Path("runs/here")) and values["algo.batch_size"] == "256"
    assert "batch_size" not in values and "num_q" not in values


def test_opac2_switches_print_as_used():
    rows = dict(console.config_rows(_record(TrainConfig(algo="opac2", env="DoggoButton2")), pathlib.Path("r")))
    assert rows["algo.activation"] == "tanh" and rows["algo.num_q"] == "1"
    assert rows["algo.state_dependent_std"] == "True" and rows["hparam.lr"] == "5e-05"
    assert rows["hparam.target_entropy"] == "derived at init"


def test_physics_overrides_and_the_printed_table(capsys):
    cfg = TrainConfig(algo="sac", env="PointGoal2", physics="timestep=0.004")
    record = _record(cfg, config.physics_options(cfg.physics))
    assert dict(console.config_rows(record, pathlib.Path("r")))["physics"] == "timestep=0.004"
    console.print_config(record, pathlib.Path("r"))
    out = capsys.readouterr().out
    assert "hparam.lr" in out and "0.0001" in out and "None" not in out
