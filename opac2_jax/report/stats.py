"""The estimators behind the tables: normalisation by a reference agent, IQM and stratified-bootstrap
percentile CIs, over final scores and over training steps.

The IQM is ``scipy.stats.trim_mean(x, 0.25)`` over the pooled scores (rliable's definition); CIs are
95% percentile intervals from a stratified bootstrap (seeds resampled with replacement within each
task, Agarwal et al. 2021). Normalisation follows Appendix B: reward r = i - beta*c over the reference
agent's incentive, cost over its cost. Mode ``ppo`` uses SG's unconstrained-PPO characteristic
scores (``reference_scores.py``); mode ``runs`` uses the members trained with ``beta == 0`` among the
given runs: per env, the beta=0 group with the highest mean final incentive (the paper took the
better of PPO/TRPO) gives the incentive and cost references. Envs with no beta=0 members fall back
to the PPO table, with a note.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy.stats import trim_mean

from opac2_jax.report import reference_scores as refs
from opac2_jax.report.load import FinalScore, Member, common_steps, companion_keys, groups_of, member_matrix, series

CI_SIZE = 0.95
IQM_CUT = 0.25
# Largest bootstrap block held in memory at once for the curves (float64 elements, ~32 MB).
_CURVE_BLOCK = 4_000_000


# ----------------------------------------------------------------------------------------------
# References and normalisation


def run_references(scores: Sequence[FinalScore]) -> dict[str, refs.Reference]:
    """Per env, the beta=0 group with the highest mean final incentive, as the reference agent."""
    by_env: dict[str, dict[str, list[FinalScore]]] = {}
    for score in scores:
        if score.member.beta == 0.0:
            by_env.setdefault(score.member.env, {}).setdefault(score.member.group, []).append(score)
    out = {}
    for env, groups in by_env.items():
        group, best = max(groups.items(), key=lambda item: np.nanmean([s.incentive for s in item[1]]))
        out[env] = refs.Reference(
            ret=float(np.nanmean([s.incentive for s in best])),
            cost=float(np.nanmean([s.cost for s in best])),
            source=f"beta=0 runs of {group} ({len(best)} seeds)",
        )
    return out


def build_references(scores: Sequence[FinalScore], mode: str) -> tuple[dict[str, refs.Reference], list[str]]:
    """The reference of every env present, and notes on fallbacks or unknown envs."""
    from_runs = run_references(scores) if mode == "runs" else {}
    table, notes = {}, []
    for env in sorted({s.member.env for s in scores}, key=refs.env_sort_key):
        if env in from_runs:
            table[env] = from_runs[env]
        elif env in refs.PPO_REFERENCE:
            table[env] = refs.PPO_REFERENCE[env]
            if mode == "runs":
                notes.append(f"{env}: no beta=0 members, used the SG PPO reference")
        else:
            notes.append(f"{env}: no reference score, left out of normalised results")
    return table, notes


def normalise(scores: Sequence[FinalScore], table: dict[str, refs.Reference]) -> None:
    """Fill in normalised reward and cost in place (NaN where the env has no usable reference)."""
    for score in scores:
        ref = table.get(score.member.env)
        if ref is not None:
            score.norm_reward = refs.normalise_reward(score.reward, ref)
            score.norm_cost = refs.normalise_cost(score.cost, ref)


# ----------------------------------------------------------------------------------------------
# Statistics


def iqm(values: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Interquartile mean: the mean after cutting 25% of the values from each end (Agarwal et al. 2021)."""
    return trim_mean(values, IQM_CUT, axis=axis)


def mean(values: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Plain mean, reported next to the IQM."""
    return np.mean(values, axis=axis)


def stratified_resample(strata: Sequence[np.ndarray], reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` bootstrap samples, each resampling every task's seeds with replacement within that task.

    Each stratum is an array whose first axis is seeds (extra trailing axes, e.g. steps, ride along).
    Returns shape (reps, total seeds, ...). Draws task by task, ``rng.integers(0, n, (reps, n))``.
    """
    blocks = [np.asarray(s)[rng.integers(0, len(s), size=(reps, len(s)))] for s in strata]
    return np.concatenate(blocks, axis=1)


def percentile_ci(boot: np.ndarray, size: float = CI_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """Percentile-method bounds over the first axis (rliable's default method)."""
    tail = 100.0 * (1.0 - size) / 2.0
    low, high = np.percentile(boot, [tail, 100.0 - tail], axis=0)
    return low, high


@dataclasses.dataclass
class Estimate:
    """A point estimate with its bootstrap confidence interval."""

    point: float
    low: float
    high: float

    def as_dict(self) -> dict:
        """JSON form, with NaN written as null."""
        return {k: json_float(v) for k, v in dataclasses.asdict(self).items()}


def interval_estimate(
    strata: Sequence[np.ndarray],
    statistic: Callable[..., np.ndarray],
    reps: int,
    rng: np.random.Generator,
    size: float = CI_SIZE,
) -> Estimate:
    """Statistic of the pooled scores and its stratified-bootstrap percentile CI."""
    pooled = np.concatenate([np.asarray(s, dtype=float) for s in strata])
    boot = statistic(stratified_resample(strata, reps, rng), axis=1)
    low, high = percentile_ci(boot, size)
    return Estimate(float(statistic(pooled)), float(low), float(high))


def strata_by_env(scores: Sequence[FinalScore], field: str) -> dict[str, np.ndarray]:
    """Finite values of one field, split by env (the bootstrap strata)."""
    out: dict[str, list[float]] = {}
    for score in scores:
        value = getattr(score, field)
        if math.isfinite(value):
            out.setdefault(score.member.env, []).append(value)
    return {env: np.asarray(out[env]) for env in sorted(out, key=refs.env_sort_key)}


def aggregate(scores: Sequence[FinalScore], reps: int, seed: int) -> dict[str, dict]:
    """Per algorithm: IQM and mean (with CIs) of normalised reward and cost over seeds and tasks."""
    rng = np.random.default_rng(seed)
    out = {}
    for group, members in groups_of(scores).items():
        entry: dict = {}
        for field, name in (("norm_reward", "reward"), ("norm_cost", "cost")):
            strata = list(strata_by_env(members, field).values())
            if not strata:
                entry[name] = None
                continue
            entry[name] = {
                "iqm": interval_estimate(strata, iqm, reps, rng).as_dict(),
                "mean": interval_estimate(strata, mean, reps, rng).as_dict(),
                "n_scores": int(sum(len(s) for s in strata)),
            }
        entry["tasks"] = sorted({s.member.env for s in members if math.isfinite(s.norm_reward)}, key=refs.env_sort_key)
        out[group] = entry
    return out


# ----------------------------------------------------------------------------------------------
# IQM over training steps


def bootstrap_curve(strata: Sequence[np.ndarray], reps: int, rng: np.random.Generator) -> dict[str, list]:
    """IQM per step with percentile CIs; resamples seeds within tasks, same draw for every step."""
    pooled = np.concatenate(strata, axis=0)
    n_steps = pooled.shape[1]
    block = max(1, _CURVE_BLOCK // max(1, reps * pooled.shape[0]))
    draws = [rng.integers(0, len(s), size=(reps, len(s))) for s in strata]
    low, high = np.empty(n_steps), np.empty(n_steps)
    for start in range(0, n_steps, block):
        cols = slice(start, start + block)
        boot = np.concatenate([s[:, cols][d] for s, d in zip(strata, draws)], axis=1)
        low[cols], high[cols] = percentile_ci(iqm(boot, axis=1))
    return {"iqm": json_list(iqm(pooled, axis=0)), "low": json_list(low), "high": json_list(high)}


def iqm_curves(
    scores: Sequence[FinalScore], table: dict[str, refs.Reference], metric: str, reps: int, seed: int
) -> tuple[dict[str, dict], list[str]]:
    """Normalised reward/cost IQM curves per algorithm over the steps all its members share."""
    rng = np.random.default_rng(seed + 1)
    keys = companion_keys(metric)
    curves, notes = {}, []
    for group, group_scores in groups_of(scores).items():
        members = [s.member for s in group_scores if s.member.env in table]
        steps = common_steps(members, keys["reward"])
        if steps.size == 0:
            notes.append(f"{group}: members share no eval steps, no IQM curve")
            continue
        curve: dict = {"steps": json_list(steps)}
        for name, divisor in (("reward", "ret"), ("cost", "cost")):
            key_steps = common_steps(members, keys[name])
            if not set(steps.tolist()) <= set(key_steps.tolist()):
                notes.append(f"{group}: {keys[name]} missing at some steps, no {name} curve")
                continue
            strata = _curve_strata(members, keys[name], steps, table, divisor)
            if strata:
                curve[name] = bootstrap_curve(strata, reps, rng)
        curves[group] = curve
    return curves, notes


def _curve_strata(
    members: Sequence[Member], key: str, steps: np.ndarray, table: dict[str, refs.Reference], divisor: str
) -> list[np.ndarray]:
    """Per-env (seeds, steps) matrices of a key divided by the env's reference level."""
    strata = []
    for env in sorted({m.env for m in members}, key=refs.env_sort_key):
        env_members = [m for m in members if m.env == env]
        ref = getattr(table[env], divisor)
        if math.isfinite(ref) and ref > 1e-6:
            strata.append(member_matrix(env_members, key, steps) / ref)
    return strata


# ----------------------------------------------------------------------------------------------
# Mean and spread over seeds


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample std (ddof=1) of the finite values; std is NaN for a single seed."""
    arr = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return math.nan, math.nan
    return float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else math.nan


def mean_std_curve(members: Sequence[Member], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over members on the union of their steps, each member interpolated in its own range."""
    runs = [series(m, key) for m in members]
    runs = [(s, v) for s, v in runs if s.size]
    if not runs:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    grid = np.unique(np.concatenate([s for s, _ in runs]))
    table = np.full((len(runs), grid.size), np.nan)
    for row, (s, v) in enumerate(runs):
        inside = (grid >= s[0]) & (grid <= s[-1])
        table[row, inside] = np.interp(grid[inside], s, v)
    count = np.sum(np.isfinite(table), axis=0)
    mean = np.nanmean(table, axis=0)
    std = np.full(grid.size, np.nan)
    several = count > 1
    std[several] = np.nanstd(table[:, several], axis=0, ddof=1)
    return grid, mean, std


# ----------------------------------------------------------------------------------------------
# JSON-safe numbers


def json_float(value: float) -> float | None:
    """JSON has no NaN: write null instead."""
    return float(value) if math.isfinite(value) else None


def json_list(values: np.ndarray) -> list:
    """Array to a JSON-safe list."""
    return [json_float(float(v)) for v in np.asarray(values, dtype=float)]
