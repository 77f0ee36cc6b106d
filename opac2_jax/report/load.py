"""Run directories into members and final scores: every record the report reads comes through here,
from ``opac2_jax.run.folder``.

Groups. Members are grouped by algorithm label and env. The label is ``config["algo"]``, plus
``:<variant>`` where ``config["variant"]`` is not ``default``, plus non-default static switches
(``entropy`` other than ``bonus``, ``num_q`` other than 2, ``reset_every`` above 0, ``matmul_precision`` other
than ``highest``, an ``episode_length`` set), plus every hparam that differs between
the members of one run (other than the seed), plus ``beta=0`` for cost-free members. Runs of one
algorithm whose hparams differ only between runs (e.g. a per-env beta) therefore pool into one group.

Final scores. A member's final score is the mean of the last ``k`` records that hold a finite value
of the metric; with evaluation every 20k steps and k = 5 that is the last ~100k steps, which evens
out evaluation noise.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from opac2_jax.report import reference_scores as refs
from opac2_jax.run import folder as rundir
from opac2_jax.run.folder import RunDirError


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
    (``reset_every=200000``), matmul precision (``matmul_precision=tf32``) and episode length
    (``episode_length=100``), as train.py records them: a run with resets is never pooled with one
    without, nor a TF32 run with an fp32 one, nor a run of shorter episodes with the paper's."""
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
    if train_config.get("episode_length") is not None:  # not the task's own episodes
        parts.append(f"episode_length={train_config['episode_length']}")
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


# The paper's value diagnostics (Fig. 1): final Q error, in return units and over mean |MC return|,
# and validation TD-error variance, averaged over the same last k eval records.
DIAG_COLUMNS = ("q_error", "q_error_norm", "td_val_var")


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
# Grouping


def groups_of(scores: Sequence[FinalScore]) -> dict[str, list[FinalScore]]:
    """Scores by algorithm label, in display order (OPAC² first, then alphabetical)."""
    out: dict[str, list[FinalScore]] = {}
    for score in scores:
        out.setdefault(score.member.group, []).append(score)
    return {g: out[g] for g in sorted(out, key=group_sort_key)}


def group_sort_key(label: str) -> tuple[int, str]:
    """OPAC² first, so it keeps the first colour and row everywhere."""
    return (0 if label.lower().startswith("opac") else 1, label.lower())


def by_group_env(members: Sequence[Member]) -> dict[tuple[str, str], list[Member]]:
    """Members keyed by (algorithm label, env)."""
    out: dict[tuple[str, str], list[Member]] = {}
    for member in members:
        out.setdefault((member.group, member.env), []).append(member)
    return out


# ----------------------------------------------------------------------------------------------
# Aligned steps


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
