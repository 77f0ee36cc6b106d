"""The paper's figures from run directories: learning curves, IQM with CIs and value diagnostics.

Usage::

    python -m opac2_jax.plot RUN_DIRS... --out DIR [--metric eval/reward] [--last-k 5]
                             [--reps 2000] [--seed 0] [--reference ppo|runs]

Writes PNGs under ``--out`` only (``plot_notes.txt`` lists what was skipped and why):

* ``curves_reward.png``, ``curves_cost.png``, ``curves_incentive.png``: per-env learning curves,
  mean ± std (ddof=1) over seeds, one line per algorithm (Figs. 7 and 8);
* ``iqm.png``: IQM of normalised reward and cost per algorithm with 95% stratified-bootstrap CIs
  (Fig. 2); ``iqm_curve.png``: the same IQMs over training steps, where the steps align;
* ``diag_q_error.png``, ``diag_q_error_norm.png``, ``diag_td_val_var.png``: per-env diagnostic curves
  (Figs. 1 and 4; ``diag/td_val_var`` is the mean δ² over held-out transitions, the paper's "validation
  TD-error variance"), and ``diagnostics_<env>.png``: reward, Q error (return units) and TD variance of one env side by side
  (the layout of Fig. 1).

Statistics come from ``opac2_jax.report.tables.analyse`` (same flags, same meaning as ``python -m
opac2_jax.analysis``). A panel without finite data shows a note instead of a curve; a figure without
any data is not written.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import EngFormatter  # noqa: E402

from opac2_jax.report import reference_scores as refs  # noqa: E402
from opac2_jax.report import tables  # noqa: E402
from opac2_jax.report.load import Member, by_group_env, companion_keys, group_sort_key  # noqa: E402
from opac2_jax.report.stats import mean_std_curve  # noqa: E402
from opac2_jax.run.folder import RunDirError  # noqa: E402

PROG = "opac2_jax.plot"
DPI = 120

# (file stem, key or None for the --metric companion, title, y label, log y allowed, zero line)
CURVE_FIGS = (
    ("curves_reward", "reward", "Reward r = i − βc", "episode reward", False, False),
    ("curves_cost", "cost", "Cost", "episode cost", False, False),
    ("curves_incentive", "incentive", "Incentive i", "episode incentive", False, False),
)
DIAG_FIGS = (
    ("diag_q_error", "diag/q_error", "Q estimation error (Q − MC return)", "Q error", False, True),
    ("diag_q_error_norm", "diag/q_error_norm", "Normalised Q error", "Q error / mean |MC return|", False, True),
    ("diag_td_val_var", "diag/td_val_var", "Validation TD-error variance", "mean δ² on held-out data", True, False),
)


# ----------------------------------------------------------------------------------------------
# Colours


def group_colors(groups: Sequence[str]) -> dict[str, tuple]:
    """One fixed colour per algorithm across every figure (OPAC² first)."""
    cmap = plt.get_cmap("tab10")
    ordered = sorted(set(groups), key=group_sort_key)
    return {g: cmap(i % 10) for i, g in enumerate(ordered)}


# ----------------------------------------------------------------------------------------------
# Figure helpers


def grid_figure(n_panels: int, title: str) -> tuple[plt.Figure, list[plt.Axes]]:
    """A figure with up to three panels per row, titled, with constrained layout."""
    ncols = min(3, max(1, n_panels))
    nrows = math.ceil(n_panels / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.3 * ncols, 3.1 * nrows + 0.9), squeeze=False,
                             layout="constrained")
    flat = list(axes.ravel())
    for ax in flat[n_panels:]:
        ax.set_visible(False)
    fig.suptitle(title)
    return fig, flat[:n_panels]


def format_steps_axis(ax: plt.Axes) -> None:
    """Env steps with k/M prefixes, so long runs read at a glance."""
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.set_xlabel("env steps")


def empty_panel(ax: plt.Axes, message: str) -> None:
    """Mark a panel that has nothing to show, instead of failing."""
    ax.text(0.5, 0.5, message, ha="center", va="center", transform=ax.transAxes, color="0.4", wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def add_legend(fig: plt.Figure, colors: dict[str, tuple], groups: Sequence[str]) -> None:
    """One legend for the whole figure, below the panels."""
    shown = sorted(set(groups), key=group_sort_key)
    handles = [Line2D([], [], color=colors[g], lw=2, label=g) for g in shown]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4), frameon=False)


def save(fig: plt.Figure, path: Path) -> Path:
    """Write a PNG and free the figure."""
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _marker(steps: np.ndarray) -> str | None:
    """Points are marked on short series, so a run stopped after one or two evals still shows."""
    return "o" if steps.size <= 3 else None


def draw_curves(ax: plt.Axes, cells: dict[str, list[Member]], key: str, colors: dict) -> list[str]:
    """Mean ± std lines of one key per algorithm in one panel; returns the algorithms drawn."""
    drawn = []
    for group, members in sorted(cells.items(), key=lambda item: group_sort_key(item[0])):
        steps, mu, sd = mean_std_curve(members, key)
        if not steps.size:
            continue
        ax.plot(steps, mu, color=colors[group], lw=1.6, marker=_marker(steps))
        ax.fill_between(steps, mu - sd, mu + sd, color=colors[group], alpha=0.2, lw=0)
        if steps.size == 1:  # a band needs two points: show the spread as an error bar instead
            ax.errorbar(steps, mu, yerr=sd, color=colors[group], capsize=3, lw=1.2)
        drawn.append(group)
    return drawn


def _positive_only(ax: plt.Axes) -> bool:
    """True when every plotted y value is positive, so a log axis is safe."""
    ys = [line.get_ydata() for line in ax.get_lines()]
    values = np.concatenate([np.asarray(y, dtype=float) for y in ys]) if ys else np.zeros(0)
    values = values[np.isfinite(values)]
    return bool(values.size) and bool(np.all(values > 0))


def style_panel(ax: plt.Axes, title: str, ylabel: str, log_y: bool, zero_line: bool) -> None:
    """Title, labels and the optional log scale / zero line of a curve panel."""
    ax.set_title(title)
    ax.set_ylabel(ylabel)
    format_steps_axis(ax)
    ax.grid(alpha=0.3)
    if log_y and _positive_only(ax):
        ax.set_yscale("log")
    if zero_line:
        ax.axhline(0.0, color="0.3", lw=0.8, ls="--")


# ----------------------------------------------------------------------------------------------
# Figures


def per_env_figure(
    members: Sequence[Member], key: str, title: str, ylabel: str, log_y: bool, zero_line: bool,
    colors: dict, path: Path, notes: list[str],
) -> Path | None:
    """A grid of per-env curves of one key; None (with a note) when no member logged it."""
    cells = by_group_env(members)
    envs = sorted({env for _, env in cells}, key=refs.env_sort_key)
    fig, axes = grid_figure(len(envs), f"{title} ({key})")
    drawn_any: list[str] = []
    for ax, env in zip(axes, envs):
        env_cells = {g: m for (g, e), m in cells.items() if e == env}
        drawn = draw_curves(ax, env_cells, key, colors)
        drawn_any += drawn
        if drawn:
            style_panel(ax, env, ylabel, log_y, zero_line)
            notes += [f"{path.name}: {env}: {g} has no finite {key}" for g in env_cells if g not in drawn]
        else:
            ax.set_title(env)
            empty_panel(ax, f"no finite {key}")
            notes.append(f"{path.name}: {env} has no finite {key}")
    if not drawn_any:
        plt.close(fig)
        notes.append(f"{path.name}: no member logged {key}, figure skipped")
        return None
    add_legend(fig, colors, drawn_any)
    return save(fig, path)


def iqm_figure(result: dict, colors: dict, path: Path, notes: list[str]) -> Path | None:
    """Fig. 2: IQM of normalised reward and cost per algorithm, with 95% CI whiskers."""
    entries = result["aggregate"]
    groups = [g for g in entries if entries[g].get("reward") or entries[g].get("cost")]
    if not groups:
        notes.append(f"{path.name}: no normalised scores, figure skipped")
        return None
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 0.55 * len(groups) + 1.9), layout="constrained")
    for ax, name, label in zip(axes, ("reward", "cost"), ("normalised reward", "normalised cost")):
        iqm_panel(ax, entries, groups, name, colors)
        ax.set_title(f"IQM {label}")
        ax.set_xlabel(f"{label} (÷ reference {'incentive' if name == 'reward' else 'cost'})")
    axes[1].set_yticklabels([])
    s = result["settings"]
    fig.suptitle(f"IQM over seeds × tasks, 95% stratified bootstrap CI "
                 f"({s['reps']} resamples; reference: {s['reference']})", fontsize="medium")
    return save(fig, path)


def iqm_panel(ax: plt.Axes, entries: dict, groups: Sequence[str], name: str, colors: dict) -> None:
    """Horizontal bars at the IQM with CI whiskers, one row per algorithm (top = first)."""
    ys = np.arange(len(groups))[::-1]
    for y, group in zip(ys, groups):
        est = (entries[group].get(name) or {}).get("iqm")
        if not est or est["point"] is None:
            ax.text(0.0, y, "  no data", va="center", color="0.4")
            continue
        low = est["point"] if est["low"] is None else est["low"]
        high = est["point"] if est["high"] is None else est["high"]
        ax.barh(y, est["point"], color=colors[group], alpha=0.35, height=0.6)
        ax.errorbar(est["point"], y, xerr=[[est["point"] - low], [high - est["point"]]], fmt="o",
                    color=colors[group], capsize=4, lw=1.5)
    ax.set_yticks(ys, groups)
    ax.axvline(0.0, color="0.3", lw=0.8)
    ax.grid(axis="x", alpha=0.3)


def iqm_curve_figure(result: dict, colors: dict, path: Path, notes: list[str]) -> Path | None:
    """IQM of normalised reward and cost over training steps with CI bands, one line per algorithm."""
    curves = result.get("curves") or {}
    if not curves:
        notes.append(f"{path.name}: no IQM curves (steps do not align or --no-curves), figure skipped")
        return None
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.9), layout="constrained")
    for ax, name in zip(axes, ("reward", "cost")):
        for group, curve in curves.items():
            if name not in curve:
                continue
            steps = np.asarray(curve["steps"], dtype=float)
            cols = [np.asarray(curve[name][k], dtype=float) for k in ("iqm", "low", "high")]
            ax.plot(steps, cols[0], color=colors[group], lw=1.6, marker=_marker(steps))
            ax.fill_between(steps, cols[1], cols[2], color=colors[group], alpha=0.2, lw=0)
        style_panel(ax, f"IQM normalised {name}", f"normalised {name}", False, False)
    add_legend(fig, colors, list(curves))
    fig.suptitle("IQM over seeds × tasks during training, 95% stratified bootstrap CI", fontsize="medium")
    return save(fig, path)


def env_diagnostics_figure(
    members: Sequence[Member], env: str, reward_key: str, colors: dict, path: Path, notes: list[str]
) -> Path | None:
    """Fig. 1 layout for one env: reward, Q error and validation TD variance side by side.

    The Q error is in return units here: its normalised form divides by mean |MC return|, which
    nears 0 for a policy that does nothing (SAC and TD3 on PointGoal2), and then swamps the panel."""
    cells = {g: m for (g, e), m in by_group_env(members).items() if e == env}
    panels = ((reward_key, "Reward r = i − βc", "episode reward", False, False),) + tuple(
        (key, title, ylabel, log_y, zero)
        for stem, key, title, ylabel, log_y, zero in DIAG_FIGS
        if stem != "diag_q_error_norm"
    )
    fig, axes = plt.subplots(1, len(panels), figsize=(4.3 * len(panels), 3.6), layout="constrained")
    drawn_any: list[str] = []
    for ax, (key, title, ylabel, log_y, zero) in zip(axes, panels):
        drawn = draw_curves(ax, cells, key, colors)
        drawn_any += drawn
        if drawn:
            style_panel(ax, title, ylabel, log_y, zero)
        else:
            ax.set_title(title)
            empty_panel(ax, f"no finite {key}")
    if not drawn_any:
        plt.close(fig)
        notes.append(f"{path.name}: nothing to draw, figure skipped")
        return None
    fig.suptitle(f"{env}: learning diagnostics (mean ± std over seeds)")
    add_legend(fig, colors, drawn_any)
    return save(fig, path)


def render_all(result: dict, members: Sequence[Member], out: Path) -> tuple[list[Path], list[str]]:
    """Every figure into ``out``; returns the files written and the notes on what was skipped."""
    out.mkdir(parents=True, exist_ok=True)
    colors = group_colors([m.group for m in members])
    keys = companion_keys(result["settings"]["metric"])
    notes: list[str] = []
    written = [
        per_env_figure(members, keys[which], title, ylabel, log_y, zero, colors, out / f"{stem}.png", notes)
        for stem, which, title, ylabel, log_y, zero in CURVE_FIGS
    ]
    written += [iqm_figure(result, colors, out / "iqm.png", notes),
                iqm_curve_figure(result, colors, out / "iqm_curve.png", notes)]
    written += [
        per_env_figure(members, key, title, ylabel, log_y, zero, colors, out / f"{stem}.png", notes)
        for stem, key, title, ylabel, log_y, zero in DIAG_FIGS
    ]
    for env in sorted({m.env for m in members}, key=refs.env_sort_key):
        path = out / f"diagnostics_{env}.png"
        written.append(env_diagnostics_figure(members, env, keys["reward"], colors, path, notes))
    return [p for p in written if p is not None], notes


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The CLI of this module (the statistics flags are those of opac2_jax.report.tables)."""
    parser = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR")
    parser.add_argument("--out", type=Path, required=True, help="output directory for the PNGs")
    parser.add_argument("--metric", default=tables.DEFAULT_METRIC)
    parser.add_argument("--last-k", type=int, default=tables.DEFAULT_LAST_K)
    parser.add_argument("--reps", type=int, default=tables.DEFAULT_REPS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reference", choices=("ppo", "runs"), default="ppo")
    tables.add_max_step(parser)
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point: 0 on success, 2 on unreadable input."""
    args = parse_args(argv)
    if (status := tables.check_args(args, PROG)) is not None:
        return status
    try:
        result, scores = tables.analyse(args.run_dirs, args.metric, args.last_k, args.reps, args.seed,
                                        args.reference, max_step=args.max_step)
    except RunDirError as err:
        return tables.fail(str(err), PROG)
    members = [s.member for s in scores]
    written, notes = render_all(result, members, args.out)
    notes = result["notes"] + notes
    if notes:
        (args.out / "plot_notes.txt").write_text("".join(f"{n}\n" for n in notes))
        for note in notes:
            print(f"{PROG}: note: {note}", file=sys.stderr)
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
