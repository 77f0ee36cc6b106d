"""The paper's per-environment settings, written once beside the algorithms.

Sources: Table 1 and Appendix B of the paper (learning rates, Doggo β, which OPAC² policies have a
state-dependent std), and Markowitz et al. 2023 for the Point/Car β (spec §11.1).
"""

from __future__ import annotations

# Reward-penalty weight β of r = i - β c (Markowitz et al. 2023 for Point/Car; paper Table 2 for Doggo).
BETA = {
    "PointGoal2": 0.075, "CarGoal2": 0.075,
    "PointButton2": 0.05, "CarButton2": 0.05,
    "PointPush2": 0.025, "CarPush2": 0.025,
    "DoggoGoal2": 0.025, "DoggoButton2": 0.0125, "DoggoPush2": 0.00625,
    "ToyPointGoal": 0.1, "ToyPointGoalWide": 0.05,
}


def learning_rate(env: str) -> float:
    """Appendix B: 1e-4 for Point and Car, 5e-5 for every Doggo experiment."""
    return 5e-5 if env.startswith("Doggo") else 1e-4


def opac2_state_dependent_std(env: str) -> bool:
    """Appendix B: OPAC²'s std depends on the state for Doggo and for every Button task."""
    return env.startswith("Doggo") or "Button" in env
