"""Every per-member hyperparameter, declared once: default, allowed values and the one-line help.

The learners' `HParams` take their fields from here (`field(name)`), and train.py's hyperparameter
flags are generated from the same table (`opac2_jax.run.flags`), so a new hyperparameter is written
in one place. JAX-free, so the command line is parsed and checked before JAX loads.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from opac2_jax.allowed_values import option


@dataclasses.dataclass(frozen=True)
class Hyperparameter:
    """One traced scalar: vmappable like seeds, so a comma list of values becomes extra members."""

    name: str
    default: float
    domain: str
    help: str
    flag: bool = True  # a train.py flag (comma lists allowed)


TABLE: dict[str, Hyperparameter] = {h.name: h for h in (
    Hyperparameter("lr", 1e-4, "(0, inf)", "Learning rate of every network (default 1e-4; 5e-5 for Doggo)."),
    Hyperparameter("alpha_lr", 5e-4, "(0, inf)", "Learning rate of log α (default 5e-4)."),
    Hyperparameter("beta", 0.0, "[0, inf)",
                   "Cost weight β of r = i - β c (default per env, spec §11.1 / paper Table 2)."),
    Hyperparameter("gamma", 0.99, "[0, 1)", "Discount (default 0.99)."),
    Hyperparameter("tau", 0.995, "[0, 1]", "Polyak coefficient ρ of the target networks (default 0.995)."),
    Hyperparameter("policy_noise", 0.2, "[0, inf)", "TD3 target-policy smoothing noise (default 0.2)."),
    Hyperparameter("noise_clip", 0.5, "[0, inf)", "TD3 smoothing noise clip (default 0.5)."),
    Hyperparameter("expl_noise", 0.1, "[0, inf)", "TD3 exploration noise (default 0.1)."),
    Hyperparameter("target_entropy", math.nan, "(-inf, inf) or nan",
                   "Target entropy of the α update (default -|A|)."),
    Hyperparameter("init_log_alpha", 0.0, "(-inf, inf)", "Initial log α (default 0).", flag=False),
)}


def field(name: str) -> Any:
    """The dataclass field of hyperparameter `name` for a learner's HParams."""
    h = TABLE[name]
    return option(h.default, h.domain)


def flag_names() -> tuple[str, ...]:
    """The hyperparameters train.py takes as flags, in the table's order."""
    return tuple(name for name, h in TABLE.items() if h.flag)
