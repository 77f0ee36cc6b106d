"""The learners: `opac2` (the paper's), and the baselines `sac` and `td3`.

Each module exposes `Config`, `HParams`, `init`, `update`, `act`, `q_estimate`, `td_error` and
`reset_networks` (docs/CONTRACTS.md §2); the train state is `common.TrainState`.
"""

from opac2_jax.algos import common, opac2, sac, td3

ALGOS = {"opac2": opac2, "sac": sac, "td3": td3}

__all__ = ["ALGOS", "common", "opac2", "sac", "td3"]
