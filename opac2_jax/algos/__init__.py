"""The learners, `opac2` (the paper's) and the baselines `sac` and `td3`, in one registry.

Each module defines `Config`, `HParams`, `init`, `update`, `act`, `q_estimate`, `td_error` and
`reset_networks` (docs/CONTRACTS.md §2), and where its tasks' Configs may differ within one packed
program, `pack_configs` and `to_packed` (else those of `common`); `ALGORITHMS[name]` bundles them into one `Algorithm`
record, which the loop and the evaluation receive. The train state is `common.TrainState`.
"""

from __future__ import annotations

import dataclasses
from types import ModuleType
from typing import Any, Callable

from opac2_jax.algos import common, opac2, sac, td3


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """One learner: its static `Config` (part of the compiled program), its vmappable `HParams`
    and the pure functions the loop and the evaluation call."""

    name: str
    Config: type
    HParams: type
    init: Callable[..., Any]
    update: Callable[..., Any]
    act: Callable[..., Any]
    q_estimate: Callable[..., Any]
    td_error: Callable[..., Any]
    reset_networks: Callable[..., Any]
    pack_configs: Callable[..., Any] = common.pack_configs
    """The one Config of a program packing tasks with the given Configs (ValueError where they cannot share one)."""
    to_packed: Callable[..., Any] = common.to_packed
    """A member's fresh train state, made under its task's Config, in the packed program's Config."""
    options: frozenset[str] = frozenset()
    """The static train.py switches (TrainConfig fields) that set fields of this learner's Config."""
    deterministic_eval: bool = False
    """Score the Q error on the mean-action evaluation episodes (the policy the critic evaluates)."""

    @classmethod
    def from_module(cls, name: str, module: ModuleType, options: tuple[str, ...] = (),
                    deterministic_eval: bool = False) -> "Algorithm":
        """The record of a module that follows the algorithm contract."""
        return cls(name=name, Config=module.Config, HParams=module.HParams, init=module.init,
                   update=module.update, act=module.act, q_estimate=module.q_estimate,
                   td_error=module.td_error, reset_networks=module.reset_networks,
                   pack_configs=getattr(module, "pack_configs", common.pack_configs),
                   to_packed=getattr(module, "to_packed", common.to_packed),
                   options=frozenset(options), deterministic_eval=deterministic_eval)

    def config_fields(self) -> frozenset[str]:
        """Names of the static settings."""
        return frozenset(f.name for f in dataclasses.fields(self.Config))

    def hparam_fields(self) -> frozenset[str]:
        """Names of the per-member hyperparameters."""
        return frozenset(f.name for f in dataclasses.fields(self.HParams))


ALGORITHMS: dict[str, Algorithm] = {
    a.name: a for a in (
        Algorithm.from_module("opac2", opac2, options=("variant", "entropy")),
        Algorithm.from_module("sac", sac, options=("num_q",)),
        # TD3's critic evaluates its deterministic actor, so its Q error is scored on mean actions.
        Algorithm.from_module("td3", td3, options=("num_q",), deterministic_eval=True),
    )
}


def get(name: str) -> Algorithm:
    """The registered algorithm called `name`; ValueError naming the valid ones otherwise."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algo {name!r}; choose one of {', '.join(ALGORITHMS)}") from None


__all__ = ["ALGORITHMS", "Algorithm", "get", "common", "opac2", "sac", "td3"]
