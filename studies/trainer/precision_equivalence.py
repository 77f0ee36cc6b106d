"""Does a reduced-precision run (TF32 or bf16 matmuls) learn what an fp32 run of the same task and
seeds learns? The project's analysis (`opac2_jax.report`) on both, at the budget both reached.

    python -m studies.trainer.precision_equivalence results/PointGoal2/opac2 runs/gpu/PointGoal2/opac2_tf32 \\
        --out precision_tf32.json

For each metric (stochastic `eval/reward` and mean-action `eval_det/reward`): the IQM of normalised
reward and cost per run with its 95% stratified-bootstrap CI (`opac2_jax.analysis`'s aggregate),
and the candidate's IQM minus the reference's with a CI from bootstraps of the two runs' seeds
drawn independently. Records past the last evaluation both runs reached are left out, so a run
cut short compares at its own budget. Each run's commit, card, engine, matmul precision and
package versions come along, and the ones that differ between the two are listed: they are what
the comparison does not hold fixed besides the precision. With 5 seeds a CI of the difference that
holds 0 says no difference was found at that size, not that there is none. Writes the JSON at
--out and a Markdown table beside it (same name, .md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from opac2_jax.report import load, stats, tables
from opac2_jax.run import folder as rundir
from sweeps.estimate import card, run_engine

METRICS = ("eval/reward", "eval_det/reward")
FIELDS = (("norm_reward", "reward"), ("norm_cost", "cost"))


def last_eval_step(run_dir: Path, metric: str = METRICS[0]) -> int:
    """The last evaluation step every member of `run_dir` reached (0 with none)."""
    steps = [load.series(m, metric)[0] for m in load.load_run(run_dir)]
    return int(min((s[-1] if s.size else 0) for s in steps)) if steps else 0


def _text(path: Path) -> Optional[str]:
    return path.read_text().strip() if path.exists() else None


def describe(run_dir: Path) -> dict[str, Any]:
    """What a run was: commit, card, engine, matmul precision, versions, how far it got."""
    config = rundir.read_config(run_dir)
    device = _text(run_dir / "card.txt") or config.get("device")
    timing = rundir.read_timing(run_dir)
    return {"run_dir": str(run_dir), "commit": _text(run_dir / "commit.txt"), "card": device,
            "engine": run_engine(config, card(device)),
            "matmul_precision": (config.get("train_config") or {}).get("matmul_precision", "highest"),
            "versions": config.get("versions", {}), "members": len(config.get("members", [])),
            "last_eval_step": last_eval_step(run_dir), "timing": timing}


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """What differs between two `describe` records besides the folder and how far each got."""
    out = []
    for key in ("commit", "card", "engine", "matmul_precision", "members"):
        if a[key] != b[key]:
            out.append(f"{key}: {a[key]} against {b[key]}")
    for package in sorted(set(a["versions"]) | set(b["versions"])):
        va, vb = a["versions"].get(package), b["versions"].get(package)
        if va != vb:
            out.append(f"{package}: {va or 'absent'} against {vb or 'absent'}")
    return out


def iqm_difference(reference: Sequence[load.FinalScore], candidate: Sequence[load.FinalScore], field: str,
                   reps: int, rng: np.random.Generator) -> Optional[dict[str, Any]]:
    """IQM(candidate) - IQM(reference) of one field with its percentile CI, each run's seeds
    resampled within each task on their own (None where a run has no finite value)."""
    strata = [list(stats.strata_by_env(scores, field).values()) for scores in (reference, candidate)]
    if not all(strata):
        return None
    boots = [stats.iqm(stats.stratified_resample(s, reps, rng), axis=1) for s in strata]
    low, high = stats.percentile_ci(boots[1] - boots[0])
    point = float(stats.iqm(np.concatenate(strata[1]))) - float(stats.iqm(np.concatenate(strata[0])))
    return {"point": stats.json_float(point), "low": stats.json_float(float(low)),
            "high": stats.json_float(float(high)), "holds_zero": bool(low <= 0.0 <= high)}


def compare_metric(reference: Path, candidate: Path, metric: str, budget: int, last_k: int, reps: int,
                   seed: int) -> dict[str, Any]:
    """The aggregate of both runs at `budget` for one metric, and the differences of their IQMs."""
    result, scores = tables.analyse([reference, candidate], metric, last_k, reps, seed, curves=False,
                                    max_step=budget)
    by_run = {key: [s for s in scores if s.member.run_dir == path]
              for key, path in (("reference", reference), ("candidate", candidate))}
    groups = {}
    for key, run in by_run.items():
        labels = sorted({s.member.group for s in run})
        if len(labels) != 1:
            raise ValueError(f"the {key} run holds {len(labels)} groups ({', '.join(labels) or 'no scores'}); "
                             "compare runs of one hyperparameter setting")
        groups[key] = labels[0]
    if groups["reference"] == groups["candidate"]:
        raise ValueError(f"both runs are in group {groups['reference']!r}: they do not differ in matmul precision")
    rng = np.random.default_rng(seed)
    return {"groups": groups, "aggregate": {key: result["aggregate"][g] for key, g in groups.items()},
            "difference": {name: iqm_difference(by_run["reference"], by_run["candidate"], field, reps, rng)
                           for field, name in FIELDS},
            "references": result["references"], "notes": result["notes"]}


def compare(reference: Path, candidate: Path, last_k: int = tables.DEFAULT_LAST_K,
            reps: int = tables.DEFAULT_REPS, seed: int = 0) -> dict[str, Any]:
    """The whole study's JSON (the module docstring says what is in it)."""
    runs = {"reference": describe(reference), "candidate": describe(candidate)}
    budget = min(r["last_eval_step"] for r in runs.values())
    if budget <= 0:
        raise ValueError("a run has no evaluation yet: nothing to compare")
    out = {"doc": __doc__.split("\n\n")[0].replace("\n", " "), "budget_step": budget,
           "cut_short": runs["candidate"]["last_eval_step"] < runs["reference"]["last_eval_step"],
           "last_k": last_k, "reps": reps, "seed": seed, "runs": runs,
           "differences": differences(runs["reference"], runs["candidate"]),
           "metrics": {}}
    for metric in METRICS:
        try:
            out["metrics"][metric] = compare_metric(reference, candidate, metric, budget, last_k, reps, seed)
        except rundir.RunDirError as exc:  # a metric neither run logs
            out.setdefault("notes", []).append(str(exc))
    if not out["metrics"]:
        raise ValueError(f"neither run logs {' or '.join(METRICS)}")
    return out


def _ci(estimate: Optional[dict]) -> str:
    if not estimate or estimate.get("point") is None:
        return "–"
    return f"{estimate['point']:.3f} [{estimate['low']:.3f}, {estimate['high']:.3f}]"


def markdown(result: dict[str, Any]) -> str:
    """The study as a table: per metric and run, IQM norm. reward and cost with CIs, then the differences."""
    ref, cand = result["runs"]["reference"], result["runs"]["candidate"]
    lines = [f"# Matmul precision: {cand['matmul_precision']} against {ref['matmul_precision']}\n",
             f"Final score = mean of the last {result['last_k']} evaluations up to step {result['budget_step']:,} "
             f"(the last both runs reached); IQM over seeds with 95% stratified-bootstrap CIs, {result['reps']} "
             f"resamples. Difference = candidate IQM minus reference IQM.\n",
             "| metric | run | precision | runs | IQM norm. reward | IQM norm. cost |", "|---|---|---|---|---|---|"]
    for metric, entry in result["metrics"].items():
        for key, run in (("reference", ref), ("candidate", cand)):
            agg = entry["aggregate"][key]
            lines.append(f"| {metric} | {entry['groups'][key]} | {run['matmul_precision']} | "
                         f"{(agg['reward'] or {}).get('n_scores', 0)} | {_ci((agg['reward'] or {}).get('iqm'))} | "
                         f"{_ci((agg['cost'] or {}).get('iqm'))} |")
        diff = entry["difference"]
        lines.append(f"| {metric} | difference | | | {_ci(diff['reward'])} | {_ci(diff['cost'])} |")
    lines.append("")
    for metric, entry in result["metrics"].items():
        for name, diff in entry["difference"].items():
            if diff is not None:
                verdict = "holds 0: no difference found" if diff["holds_zero"] else "excludes 0: a difference"
                lines.append(f"- {metric}, normalised {name}: the CI of the difference {verdict} at "
                             f"{ref['members']} against {cand['members']} seeds.")
    lines.append("\nWhat differs besides the precision: " + ("; ".join(result["differences"]) or "nothing recorded")
                 + ".\n")
    return "\n".join(lines)


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m studies.trainer.precision_equivalence", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("reference", type=Path, help="the fp32 run folder")
    p.add_argument("candidate", type=Path, help="the reduced-precision run folder")
    p.add_argument("--out", type=Path, required=True, help="the JSON file to write (and .md beside it)")
    p.add_argument("--last-k", type=int, default=tables.DEFAULT_LAST_K, help="evaluations averaged into a final score")
    p.add_argument("--reps", type=int, default=tables.DEFAULT_REPS, help="bootstrap resamples")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    a = p.parse_args(argv)
    if a.last_k < 1 or a.reps < 1:
        print("error: --last-k and --reps must be at least 1", file=sys.stderr)
        return 2
    try:
        result = compare(a.reference, a.candidate, a.last_k, a.reps, a.seed)
    except (rundir.RunDirError, ValueError) as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    text = markdown(result)
    a.out.with_suffix(".md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
