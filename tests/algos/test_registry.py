"""The algorithm registry: one typed record per learner, holding the module's own functions."""

import dataclasses

import pytest

from opac2_jax import algos
from opac2_jax.algos import ALGORITHMS, Algorithm, opac2, sac, td3
from opac2_jax.run.checks import validate
from opac2_jax.run.flags import ConfigError, TrainConfig

MODULES = {"opac2": opac2, "sac": sac, "td3": td3}
FUNCTIONS = ("init", "update", "act", "q_estimate", "td_error", "reset_networks")


def test_one_record_per_learner_in_a_fixed_order():
    assert list(ALGORITHMS) == ["opac2", "sac", "td3"]
    assert all(isinstance(a, Algorithm) and a.name == name for name, a in ALGORITHMS.items())


@pytest.mark.parametrize("name", sorted(MODULES))
def test_record_holds_the_modules_contract(name):
    record, module = algos.get(name), MODULES[name]
    assert record.Config is module.Config and record.HParams is module.HParams
    for fn in FUNCTIONS:
        assert getattr(record, fn) is getattr(module, fn), fn
    assert record.config_fields() == {f.name for f in dataclasses.fields(module.Config)}
    assert "beta" in record.hparam_fields() and "lr" in record.hparam_fields()


def test_only_td3_scores_its_q_error_on_mean_actions():
    assert {name for name, a in ALGORITHMS.items() if a.deterministic_eval} == {"td3"}


def test_records_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        ALGORITHMS["sac"].update = None


def test_unknown_name_lists_the_registered_ones():
    with pytest.raises(ValueError, match="opac2, sac, td3"):
        algos.get("ppo")
    with pytest.raises(ConfigError, match="opac2, sac, td3"):
        validate(TrainConfig(algo="ppo"))



def test_options_are_train_flags_that_set_config_fields():
    train_flags = {f.name for f in dataclasses.fields(TrainConfig)}
    for record in ALGORITHMS.values():
        assert record.options <= train_flags & record.config_fields(), record.name
    with pytest.raises(ConfigError, match="--num-q is an option of sac and td3"):
        validate(TrainConfig(algo="opac2", num_q=1))
    with pytest.raises(ConfigError, match="--alpha-lr: td3 has no such hyperparameter"):
        validate(TrainConfig(algo="td3", alpha_lr="1e-3"))
