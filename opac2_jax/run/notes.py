"""The start-up notes: one line for each valid value a run carries out otherwise than written."""

from __future__ import annotations

import math

from opac2_jax.run.flags import TrainConfig, flag


def adjustments(cfg: TrainConfig, step: int = 0) -> list[str]:
    """One line for each valid value the run carries out otherwise than written (rounded to whole
    iterations or chunks), for runs whose command line sets one of the options involved; `step`:
    where the run starts (a resume's checkpoint)."""
    default = TrainConfig()
    n = cfg.num_envs
    window = cfg.chunk_iterations * n  # env steps between two records
    end = cfg.end_step
    notes: list[tuple[tuple[str, ...], str]] = []
    if window != cfg.chunk_steps:
        notes.append((("chunk_steps", "num_envs"), f"--chunk-steps {cfg.chunk_steps} is not a multiple of "
                      f"--num-envs {n}: chunks are {window:,} steps"))
    if end != cfg.total_steps:
        notes.append((("total_steps", "num_envs"), f"--total-steps {cfg.total_steps} is not a multiple of "
                      f"--num-envs {n}: the run stops at {end:,} steps"))
    for name, what in (("eval_every", "evaluations run"), ("checkpoint_every", "checkpoints are written")):
        every = getattr(cfg, name)
        if every and every % window:
            due = (step // every + 1) * every
            first = min(end, math.ceil(due / window) * window)
            notes.append(((name, "chunk_steps", "num_envs"), f"{flag(name)} {every} is not a multiple of the "
                          f"{window:,}-step chunk: {what} at the end of the chunk that reaches each multiple, "
                          f"the first at {first:,}"))
    if cfg.val_fraction > 0:
        every = cfg.val_every
        if not math.isclose(1.0 / every, cfg.val_fraction, rel_tol=1e-9):
            notes.append((("val_fraction",), f"--val-fraction {cfg.val_fraction}: one iteration in {every} goes "
                          f"to the validation buffer, a fraction of {1.0 / every:.4g}"))
    start = max(n, math.ceil(max(cfg.update_after, cfg.batch_size) / n) * n)
    if start != cfg.update_after:
        notes.append((("update_after", "batch_size", "num_envs"), f"--update-after {cfg.update_after}: updates "
                      f"start at step {start:,} (whole iterations of --num-envs {n}, and at least --batch-size "
                      f"{cfg.batch_size} steps)"))
    random = math.ceil(cfg.initial_steps / n) * n
    if random != cfg.initial_steps:
        notes.append((("initial_steps", "num_envs"), f"--initial-steps {cfg.initial_steps}: actions are random "
                      f"for the first {random:,} steps (whole iterations of --num-envs {n})"))
    return [text for names, text in notes if any(getattr(cfg, k) != getattr(default, k) for k in names)]
