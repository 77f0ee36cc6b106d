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

How members are grouped and what a final score is: ``opac2_jax.report.load``; the estimators and
the references behind ``--reference ppo|runs``: ``opac2_jax.report.stats``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from opac2_jax.report import reference_scores as refs
from opac2_jax.report.load import DIAG_COLUMNS, FinalScore, final_scores, groups_of, load_runs
from opac2_jax.report.stats import CI_SIZE, aggregate, build_references, iqm_curves, json_float, mean_std, normalise
from opac2_jax.run.folder import RunDirError

PROG = "opac2_jax.analysis"
DEFAULT_METRIC = "eval/reward"
DEFAULT_LAST_K = 5
DEFAULT_REPS = 2000


# ----------------------------------------------------------------------------------------------
# Per-env table


COLUMNS = ("reward", "incentive", "cost", "norm_reward", "norm_cost")


def per_env_rows(scores: Sequence[FinalScore]) -> list[dict]:
    """One row per (env, algorithm): seeds, last step, mean and std of each final quantity."""
    rows = []
    envs = sorted({s.member.env for s in scores}, key=refs.env_sort_key)
    for env in envs:
        for group, group_scores in groups_of([s for s in scores if s.member.env == env]).items():
            row: dict = {"env": env, "algo": group, "n_seeds": len(group_scores)}
            row["min_step"] = min(s.step for s in group_scores)
            for column in COLUMNS + DIAG_COLUMNS:
                row[f"{column}_mean"], row[f"{column}_std"] = mean_std([getattr(s, column) for s in group_scores])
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
        return json_float(value)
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
