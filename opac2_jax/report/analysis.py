"""Aggregate run directories into the paper's tables: per-env finals and IQM with stratified bootstrap CIs.

Usage::

    python -m opac2_jax.analysis RUN_DIRS... --out DIR [--metric eval/reward] [--last-k 5]
                                 [--reps 2000] [--seed 0] [--reference ppo|runs]

Reads only run directories (docs/CONTRACTS.md §3) and writes only under ``--out``:

* ``per_env.md`` / ``per_env.csv``: final reward, incentive and cost (and their normalised values) per
  (algorithm, env), mean ± sample std (ddof=1) over seeds;
* ``final_scores.csv``: every member's final scores, the raw material of both tables;
* ``aggregate.md`` / ``aggregate.json``: per algorithm, the IQM (and mean) over all seeds and tasks of
  normalised reward and normalised cost, with 95% percentile CIs from a stratified bootstrap
  (seeds resampled with replacement within each task, Agarwal et al. 2021), plus the IQM curve over
  training steps where the members' eval steps align.

Statistical choices. A member's final score is the mean of the last ``k`` (default 5) records that
hold a finite value of the metric; with evaluation every 20k steps that is the last ~100k steps, which
evens out evaluation noise. The IQM is ``scipy.stats.trim_mean(x, 0.25)`` over the pooled scores
(rliable's definition). Normalisation follows Appendix B: reward r = i - beta*c over the reference
agent's incentive, cost over its cost. ``--reference ppo`` (default) uses SG's unconstrained-PPO
characteristic scores (``reference_scores.py``); ``--reference runs`` uses the members trained with
``beta == 0`` among the given runs: per env, the beta=0 group with the highest mean final incentive
(the paper took the better of PPO/TRPO) gives the incentive and cost references. Envs with no beta=0
members fall back to the PPO table, and the output says so.

Groups. Members are grouped by algorithm label and env. The label is ``config["algo"]``, plus
``:<variant>`` where ``config["variant"]`` is not ``default``, plus non-default static switches
(``entropy`` other than ``bonus``, ``num_q`` other than 2, ``reset_every`` above 0, ``matmul_precision`` other
than ``highest``), plus every hparam that differs between
the members of one run (other than the seed), plus ``beta=0`` for cost-free members. Runs of one
algorithm whose hparams differ only between runs (e.g. a per-env beta) therefore pool into one group.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
from scipy import stats

from opac2_jax.report import reference_scores as refs
from opac2_jax.run import folder as rundir
from opac2_jax.run.folder import RunDirError

PROG = "opac2_jax.analysis"
DEFAULT_METRIC = "eval/reward"
DEFAULT_LAST_K = 5
DEFAULT_REPS = 2000
CI_SIZE = 0.95
IQM_CUT = 0.25
# Largest bootstrap block held in memory at once for the curves (float64 elements, ~32 MB).
_CURVE_BLOCK = 4_000_000


# ----------------------------------------------------------------------------------------------
# Reading run directories


@dataclasses.dataclass
class Member:
    """One seed/hparam member of a run with its records; the unit that is resampled."""

    run_dir: Path
    index: int
    algo: str
    env: str
    seed: int | None
    hparams: dict
    label: str
    group: str = ""
    train: list[dict] = dataclasses.field(default_factory=list)
    eval: list[dict] = dataclasses.field(default_factory=list)

    @property
    def beta(self) -> float | None:
        """The cost weight of this member, None where the config does not say."""
        value = self.hparams.get("beta")
        return float(value) if isinstance(value, (int, float)) else None


def _to_float(value: object) -> float:
    """Coerce a logged value to float; None, empty cells and non-numbers become NaN."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value) if value.strip() else math.nan
        except ValueError:
            return math.nan
    return math.nan


def _varying_hparams(members: Sequence[dict]) -> list[str]:
    """Hparam names whose value differs between the members of one run (seed excluded)."""
    keys = sorted({key for m in members for key in (m.get("hparams") or {})} - {"seed"})
    return [k for k in keys if len({json.dumps((m.get("hparams") or {}).get(k)) for m in members}) > 1]


def _format_hparam(value: object) -> str:
    """Short text of an hparam value for a group label."""
    return f"{value:g}" if isinstance(value, float) else str(value)


# Static switches of train.py that change the algorithm, with the value that means "the paper's default".
_STATIC_DEFAULTS = {"entropy": "bonus", "num_q": 2}


def _static_parts(config: dict) -> list[str]:
    """Label parts for non-default static switches (``num_q=1``, ``entropy=none``), periodic resets
    (``reset_every=200000``) and matmul precision (``matmul_precision=tf32``), as train.py records them: a
    run with resets is never pooled with one without, nor a TF32 run with an fp32 one."""
    parts = []
    for key, default in _STATIC_DEFAULTS.items():
        value = config.get(key)
        if value not in (None, "", default):
            parts.append(f"{key}={value}")
    train_config = config.get("train_config") or {}
    reset_every = int(train_config.get("reset_every") or 0)
    if reset_every > 0:
        parts.append(f"reset_every={reset_every}")
    if train_config.get("matmul_precision") not in (None, "highest"):  # TF32 or bf16 learners, apart from fp32
        parts.append(f"matmul_precision={train_config['matmul_precision']}")
    return parts


def _group_label(config: dict, member: Member, varying: Sequence[str]) -> str:
    """Algorithm label under which the member is pooled (see the module docstring)."""
    parts = [str(config["algo"])]
    variant = config.get("variant", config.get("label"))
    if variant not in (None, "", "default"):
        parts[0] += f":{variant}"
    parts += _static_parts(config)
    parts += [f"{k}={_format_hparam(member.hparams.get(k))}" for k in varying]
    if member.beta == 0.0 and "beta" not in varying:
        parts.append("beta=0")
    return " ".join(parts)


def load_run(run_dir: Path) -> list[Member]:
    """All members of one run directory with their training and eval records."""
    config = rundir.read_config(run_dir)
    if not (run_dir / rundir.MEMBERS).is_dir():
        raise RunDirError(f"{run_dir}: no members/ directory")
    varying = _varying_hparams(config["members"])
    members = []
    for pos, spec in enumerate(config["members"]):
        spec = spec if isinstance(spec, dict) else {}
        index = int(spec.get("index", pos))
        hparams = dict(config.get("hparams") or {}) | dict(spec.get("hparams") or {})
        seed = spec.get("seed")
        member = Member(
            run_dir=run_dir,
            index=index,
            algo=str(config["algo"]),
            env=refs.canonical_env(str(config["env"])),
            seed=int(seed) if isinstance(seed, (int, float)) else None,
            hparams=hparams,
            label=str(spec.get("label", f"member {index}")),
        )
        member.group = _group_label(config, member, varying)
        member_dir = rundir.member_dir(run_dir, index)
        member.train = rundir.read_records(member_dir, rundir.TRAIN_RECORDS)
        member.eval = rundir.read_records(member_dir, rundir.EVAL_RECORDS)
        members.append(member)
    return members


def load_runs(run_dirs: Iterable[Path | str], max_step: float | None = None) -> list[Member]:
    """Members of every run directory, in the order given; a directory named twice counts once.

    `max_step` drops every record past that env step, so runs of different lengths compare at an
    equal budget (a run stopped early against the same steps of a finished one)."""
    seen: set[Path] = set()
    members = []
    for run_dir in map(Path, run_dirs):
        key = run_dir.resolve()
        if key not in seen:
            seen.add(key)
            members += load_run(run_dir)
    if max_step is not None:
        for member in members:
            member.train = [r for r in member.train if _to_float(r.get("step")) <= max_step]
            member.eval = [r for r in member.eval if _to_float(r.get("step")) <= max_step]
    return members


# ----------------------------------------------------------------------------------------------
# Series and final scores


def is_eval_key(key: str) -> bool:
    """Eval and diagnostic keys live in eval.*, all others in metrics.*."""
    return key.split("/", 1)[0] in ("eval", "eval_det", "diag")


def series(member: Member, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of a key, finite values only, sorted by step; empty arrays when absent."""
    records = member.eval if is_eval_key(key) else member.train
    pairs = [(_to_float(r.get("step")), _to_float(r.get(key))) for r in records if key in r]
    pairs = sorted((s, v) for s, v in pairs if math.isfinite(s) and math.isfinite(v))
    if not pairs:
        return np.zeros(0), np.zeros(0)
    steps, values = np.asarray(pairs, dtype=float).T
    return steps, values


def companion_keys(metric: str) -> dict[str, str]:
    """Reward, incentive and cost keys of the same source as the metric (eval/, eval_det/, train/)."""
    if "reward" not in metric:
        return {"reward": metric, "incentive": metric, "cost": metric}
    return {name: metric.replace("reward", name) for name in ("reward", "incentive", "cost")}


def final_value(values: np.ndarray, last_k: int) -> float:
    """Mean of the last k finite values (all of them if fewer); NaN if there are none."""
    return float(np.mean(values[-last_k:])) if values.size else math.nan


@dataclasses.dataclass
class FinalScore:
    """A member's final reward, incentive and cost, and how far it trained."""

    member: Member
    reward: float
    incentive: float
    cost: float
    step: float
    norm_reward: float = math.nan
    norm_cost: float = math.nan
    q_error: float = math.nan
    q_error_norm: float = math.nan
    td_val_var: float = math.nan


def final_scores(members: Sequence[Member], metric: str, last_k: int) -> tuple[list[FinalScore], list[str]]:
    """Final scores of members with a finite metric, and notes on the members skipped."""
    keys = companion_keys(metric)
    scores, notes = [], []
    for member in members:
        steps, rewards = series(member, keys["reward"])
        if not rewards.size:
            notes.append(f"{member.run_dir} member {member.index}: no finite {keys['reward']}, skipped")
            continue
        values = {name: final_value(series(member, key)[1], last_k) for name, key in keys.items()}
        diags = {name: final_value(series(member, f"diag/{name}")[1], last_k) for name in DIAG_COLUMNS}
        scores.append(FinalScore(member, values["reward"], values["incentive"], values["cost"], float(steps[-1]),
                                 **diags))
    return scores, notes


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
    return stats.trim_mean(values, IQM_CUT, axis=axis)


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
        return {k: _json_float(v) for k, v in dataclasses.asdict(self).items()}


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


def groups_of(scores: Sequence[FinalScore]) -> dict[str, list[FinalScore]]:
    """Scores by algorithm label, in display order (OPAC² first, then alphabetical)."""
    out: dict[str, list[FinalScore]] = {}
    for score in scores:
        out.setdefault(score.member.group, []).append(score)
    return {g: out[g] for g in sorted(out, key=group_sort_key)}


def group_sort_key(label: str) -> tuple[int, str]:
    """OPAC² first, so it keeps the first colour and row everywhere."""
    return (0 if label.lower().startswith("opac") else 1, label.lower())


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


def common_steps(members: Sequence[Member], key: str) -> np.ndarray:
    """Steps at which every member logged a finite value of the key (empty if none)."""
    step_sets = [set(series(m, key)[0].tolist()) for m in members]
    return np.asarray(sorted(set.intersection(*step_sets))) if step_sets else np.zeros(0)


def member_matrix(members: Sequence[Member], key: str, steps: np.ndarray) -> np.ndarray:
    """(members, steps) values of a key at the given steps, which every member is known to have."""
    rows = []
    for member in members:
        s, v = series(member, key)
        lookup = dict(zip(s.tolist(), v.tolist()))
        rows.append([lookup[t] for t in steps.tolist()])
    return np.asarray(rows, dtype=float)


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
    return {"iqm": _json_list(iqm(pooled, axis=0)), "low": _json_list(low), "high": _json_list(high)}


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
        curve: dict = {"steps": _json_list(steps)}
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
# Per-env table


COLUMNS = ("reward", "incentive", "cost", "norm_reward", "norm_cost")
# The paper's value diagnostics (Fig. 1): final Q error, in return units and over mean |MC return|,
# and validation TD-error variance, averaged over the same last k eval records.
DIAG_COLUMNS = ("q_error", "q_error_norm", "td_val_var")


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample std (ddof=1) of the finite values; std is NaN for a single seed."""
    arr = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return math.nan, math.nan
    return float(arr.mean()), float(arr.std(ddof=1)) if arr.size > 1 else math.nan


def per_env_rows(scores: Sequence[FinalScore]) -> list[dict]:
    """One row per (env, algorithm): seeds, last step, mean and std of each final quantity."""
    rows = []
    envs = sorted({s.member.env for s in scores}, key=refs.env_sort_key)
    for env in envs:
        for group, group_scores in groups_of([s for s in scores if s.member.env == env]).items():
            row: dict = {"env": env, "algo": group, "n_seeds": len(group_scores)}
            row["min_step"] = min(s.step for s in group_scores)
            for column in COLUMNS + DIAG_COLUMNS:
                row[f"{column}_mean"], row[f"{column}_std"] = _mean_std([getattr(s, column) for s in group_scores])
            rows.append(row)
    return rows


def _fmt(value: float, digits: int = 3) -> str:
    """Compact number for Markdown cells; NaN becomes an en dash."""
    if not math.isfinite(value):
        return "–"
    return f"{value:.{digits}g}" if abs(value) >= 1e4 or (value != 0 and abs(value) < 1e-2) else f"{value:.{digits}f}"


def _fmt_steps(steps: float) -> str:
    """Env steps as 20k / 5M, as the plots label them."""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(steps) >= scale:
            return f"{steps / scale:.4g}{suffix}"
    return f"{steps:.0f}"


def _pm(mean_value: float, std_value: float, digits: int = 2) -> str:
    """``mean ± std`` text; just the mean where std is undefined."""
    if not math.isfinite(std_value):
        return _fmt(mean_value, digits)
    return f"{_fmt(mean_value, digits)} ± {_fmt(std_value, digits)}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def per_env_markdown(rows: Sequence[dict], metric: str, last_k: int) -> str:
    """The per-env table as Markdown with its provenance line."""
    header = ["env", "algorithm", "seeds", "reward", "incentive", "cost", "norm. reward", "norm. cost", "steps"]
    body = [
        [r["env"], r["algo"], str(r["n_seeds"])]
        + [_pm(r[f"{c}_mean"], r[f"{c}_std"], 3 if c.startswith("norm") else 2) for c in COLUMNS]
        + [_fmt_steps(r["min_step"])]
        for r in rows
    ]
    note = (
        f"Final scores: mean of the last {last_k} finite records of `{metric}` (and its incentive/cost "
        "companions) per member; mean ± sample std over seeds. `steps` = fewest env steps of any member.\n\n"
    )
    diag_header = ["env", "algorithm", "seeds", "Q error", "Q error / mean abs(MC return)", "validation TD variance"]
    diag_body = [
        [r["env"], r["algo"], str(r["n_seeds"])]
        + [_pm(r[f"{c}_mean"], r[f"{c}_std"], 3) for c in DIAG_COLUMNS]
        for r in rows
    ]
    diag_note = (
        f"\n## Value diagnostics (paper Fig. 1)\n\nMean of the last {last_k} eval records of `diag/q_error` "
        "(critic minus discounted Monte Carlo return; negative is underestimation), `diag/q_error_norm` and "
        "`diag/td_val_var` (mean squared TD error on held-out transitions); mean ± sample std over seeds.\n\n"
    )
    return ("# Per-env final scores\n\n" + note + markdown_table(header, body) + "\n" + diag_note
            + markdown_table(diag_header, diag_body))


# ----------------------------------------------------------------------------------------------
# Output


def _json_float(value: float) -> float | None:
    """JSON has no NaN: write null instead."""
    return float(value) if math.isfinite(value) else None


def _json_list(values: np.ndarray) -> list:
    """Array to a JSON-safe list."""
    return [_json_float(float(v)) for v in np.asarray(values, dtype=float)]


def write_csv(path: Path, rows: Sequence[dict]) -> None:
    """Rows of dicts to CSV, header from the first row."""
    with path.open("w", newline="") as handle:
        if not rows:
            return
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def final_score_rows(scores: Sequence[FinalScore]) -> list[dict]:
    """Flat per-member rows for final_scores.csv."""
    return [
        {
            "algo": s.member.group,
            "env": s.member.env,
            "seed": s.member.seed,
            "beta": s.member.beta,
            "label": s.member.label,
            "run_dir": str(s.member.run_dir),
            "member": s.member.index,
            "step": s.step,
            "reward": s.reward,
            "incentive": s.incentive,
            "cost": s.cost,
            "norm_reward": s.norm_reward,
            "norm_cost": s.norm_cost,
            **{name: getattr(s, name) for name in DIAG_COLUMNS},
        }
        for s in scores
    ]


def _ci_text(estimate: dict | None) -> str:
    """``point [low, high]`` for an Estimate dict."""
    if not estimate:
        return "–"
    vals = [math.nan if estimate[k] is None else estimate[k] for k in ("point", "low", "high")]
    return f"{_fmt(vals[0])} [{_fmt(vals[1])}, {_fmt(vals[2])}]"


def aggregate_markdown(result: dict) -> str:
    """The aggregate JSON summarised as Markdown: IQM table and the references used."""
    settings = result["settings"]
    rows = []
    for group, entry in result["aggregate"].items():
        reward, cost = entry["reward"] or {}, entry["cost"] or {}
        rows.append(
            [group, str(len(entry["tasks"])), str(reward.get("n_scores", 0)),
             _ci_text(reward.get("iqm")), _ci_text(cost.get("iqm")),
             _ci_text(reward.get("mean")), _ci_text(cost.get("mean"))]
        )
    header = ["algorithm", "tasks", "runs", "IQM norm. reward", "IQM norm. cost",
              "mean norm. reward", "mean norm. cost"]
    ref_rows = [[env, _fmt(r["ret"]), _fmt(r["cost"]), r["source"]] for env, r in result["references"].items()]
    text = [
        "# Aggregate scores (Appendix B, Fig. 2)\n",
        f"Metric `{settings['metric']}`, final score = mean of the last {settings['last_k']} records. "
        f"Normalised reward = reward / reference incentive; normalised cost = cost / reference cost "
        f"(reference: `{settings['reference']}`). IQM = 25%-trimmed mean over all seeds × tasks. "
        f"Brackets: 95% percentile CI from a stratified bootstrap (seeds resampled within each task), "
        f"{settings['reps']} resamples, seed {settings['seed']}."
        + (f" Records past step {settings['max_step']:,} are ignored." if settings.get("max_step") else "") + "\n",
        markdown_table(header, rows),
        "\n## References\n",
        markdown_table(["env", "incentive (Ret)", "cost", "source"], ref_rows),
    ]
    if result["notes"]:
        text += ["\n## Notes\n", "\n".join(f"- {n}" for n in result["notes"]) + "\n"]
    return "\n".join(text)


def analyse(
    run_dirs: Sequence[Path | str],
    metric: str = DEFAULT_METRIC,
    last_k: int = DEFAULT_LAST_K,
    reps: int = DEFAULT_REPS,
    seed: int = 0,
    reference: str = "ppo",
    curves: bool = True,
    max_step: float | None = None,
) -> tuple[dict, list[FinalScore]]:
    """Everything the CLI writes, as a JSON-ready dict plus the per-member scores."""
    members = load_runs(run_dirs, max_step)
    scores, notes = final_scores(members, metric, last_k)
    if not scores:
        raise RunDirError(f"no member of the given runs has a finite value of {metric!r}")
    table, ref_notes = build_references(scores, reference)
    normalise(scores, table)
    result = {
        "settings": {"metric": metric, "last_k": last_k, "reps": reps, "seed": seed, "reference": reference,
                     "max_step": max_step,
                     "ci": f"{CI_SIZE:.0%} percentile, stratified bootstrap over seeds within tasks",
                     "run_dirs": [str(d) for d in run_dirs]},
        "references": {env: {"ret": r.ret, "cost": r.cost, "source": r.source} for env, r in table.items()},
        "aggregate": aggregate(scores, reps, seed),
        "per_env": per_env_rows(scores),
        "notes": notes + ref_notes,
    }
    if curves:
        result["curves"], curve_notes = iqm_curves(scores, table, metric, reps, seed)
        result["notes"] += curve_notes
    return result, scores


def write_outputs(out: Path, result: dict, scores: Sequence[FinalScore]) -> list[Path]:
    """Write the tables and the JSON under ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    settings = result["settings"]
    paths = {
        "per_env.md": per_env_markdown(result["per_env"], settings["metric"], settings["last_k"]),
        "aggregate.md": aggregate_markdown(result),
        "aggregate.json": json.dumps(_jsonable(result), indent=1, allow_nan=False) + "\n",
    }
    for name, text in paths.items():
        (out / name).write_text(text)
    write_csv(out / "per_env.csv", result["per_env"])
    write_csv(out / "final_scores.csv", final_score_rows(scores))
    return [out / name for name in (*paths, "per_env.csv", "final_scores.csv")]


def _jsonable(value: object) -> object:
    """Replace NaN/inf floats anywhere in a nested structure by None."""
    if isinstance(value, float):
        return _json_float(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The CLI of this module."""
    parser = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created; nothing else is written)")
    parser.add_argument("--metric", default=DEFAULT_METRIC, help="reward key; incentive/cost keys follow its prefix")
    parser.add_argument("--last-k", type=int, default=DEFAULT_LAST_K, help="records averaged into a final score")
    parser.add_argument("--reps", type=int, default=DEFAULT_REPS, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap Generator")
    parser.add_argument("--reference", choices=("ppo", "runs"), default="ppo",
                        help="ppo: SG unconstrained-PPO scores; runs: the beta=0 members given")
    parser.add_argument("--no-curves", action="store_true", help="skip the IQM-over-steps curves")
    add_max_step(parser)
    return parser.parse_args(argv)


def add_max_step(parser: argparse.ArgumentParser) -> None:
    """The --max-step flag, shared with opac2_jax.report.plot."""
    parser.add_argument("--max-step", type=int, default=None,
                        help="ignore records past this env step (compare runs at an equal budget)")


def check_args(args: argparse.Namespace, prog: str = PROG) -> int | None:
    """The checks both CLIs make before reading anything: an exit status, or None when all is well."""
    if args.last_k < 1 or args.reps < 1:
        return fail("--last-k and --reps must be at least 1", prog)
    if args.max_step is not None and args.max_step < 1:
        return fail("--max-step must be at least 1", prog)
    if args.out.exists() and not args.out.is_dir():
        return fail(f"{args.out}: --out exists and is not a directory", prog)
    return None


def fail(message: str, prog: str = PROG) -> int:
    """Print one error line to stderr and give the exit status for bad input."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point: 0 on success, 2 on unreadable input."""
    args = parse_args(argv)
    if (status := check_args(args)) is not None:
        return status
    try:
        result, scores = analyse(args.run_dirs, args.metric, args.last_k, args.reps, args.seed,
                                 args.reference, curves=not args.no_curves, max_step=args.max_step)
    except RunDirError as err:
        return fail(str(err))
    for note in result["notes"]:
        print(f"{PROG}: note: {note}", file=sys.stderr)
    for path in write_outputs(args.out, result, scores):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
