"""docs/performance.md's tables of the update from `studies.trainer.update_profile` JSONs (a script,
not a test): µs per update against the targets, time and launches by pseudocode step, and each
XLA_FLAGS setting against XLA's defaults measured on the same card.

    python -m studies.trainer.update_tables $OUT/update_profile.json $OUT/update_flags_*.json

The files of `bench_gpu.sh updates` and `bench_gpu.sh update-flags` from one host compare. Files of
other cards are refused: a ratio across cards says nothing.
"""

from __future__ import annotations

import argparse
import json
import pathlib
from typing import Iterable, Sequence

from opac2_jax.report.tables import markdown_table

# OPAC²'s targets, µs per update of all members on one H100 (fp32 = "highest").
TARGETS_US = {("highest", 5): 150.0, ("highest", 80): 1000.0, ("tf32", 5): 110.0, ("tf32", 80): 600.0}
STEPS = ("Q", "V", "pi", "alpha", "target", "noise", "checks", "other", "unnamed", "unmatched")
DEFAULTS = "XLA's defaults"


def load(paths: Iterable[pathlib.Path]) -> list[dict]:
    """Every timed row of the files, each with its file's XLA_FLAGS and card (rows that failed are left out).
    ValueError where the files come from different cards."""
    rows, cards = [], set()
    for path in paths:
        data = json.loads(pathlib.Path(path).read_text())
        card, flags = data.get("device_kind", "?"), data.get("xla_flags", "") or DEFAULTS
        cards.add(card)
        rows += [{**row, "xla_flags": flags, "device_kind": card} for row in data["rows"] if "us_per_update" in row]
    if len(cards) > 1:
        raise ValueError(f"the files come from different cards ({', '.join(sorted(cards))}): compare one card's rows")
    return rows


def _key(row: dict) -> tuple:
    return (row["algo"], row["members"], row["precision"])


def _table(header: Sequence[str], lines: Iterable[Sequence[object]]) -> str:
    return markdown_table(header, [[str(c) for c in line] for line in lines]).rstrip("\n")


def _us(x: float) -> str:
    return f"{x:,.1f}"


def timing_table(rows: Sequence[dict]) -> str:
    """µs per update, launches and matmul rate under XLA's defaults, with OPAC²'s target where it has one."""
    lines = []
    for r in sorted((r for r in rows if r["xla_flags"] == DEFAULTS), key=_key):
        target = TARGETS_US.get((r["precision"], r["members"])) if r["algo"] == "opac2" else None
        verdict = "—" if target is None else f"{target:,.0f}: {'met' if r['us_per_update'] <= target else 'not met'}"
        rate = r.get("gemm_tflop_per_s")
        lines.append((r["algo"], r["members"], r["precision"], _us(r["us_per_update"]), verdict,
                      r.get("launches_per_update", "—"), "—" if rate is None else f"{rate:.1f}", r.get("label", "")))
    return _table(("learner", "members", "precision", "µs per update", "target µs", "launches", "GEMM TFLOP/s",
                   "label"), lines)


def steps_table(rows: Sequence[dict]) -> str:
    """Device µs per update (and launches) by step, for the traced rows under XLA's defaults."""
    lines = []
    for r in sorted((r for r in rows if r["xla_flags"] == DEFAULTS and "us_by_step" in r.get("trace", {})), key=_key):
        us, launches = r["trace"]["us_by_step"], r.get("launches_by_step", {})
        cells = [f"{us[s]:,.1f} ({launches.get(s, 0)})" if s in us else
                 (f"— ({launches[s]})" if s in launches else "—") for s in STEPS]
        lines.append((r["algo"], r["members"], r["precision"], *cells, _us(r["trace"]["busy_us_per_update"])))
    return _table(("learner", "members", "precision", *STEPS, "busy"), lines)


def flags_table(rows: Sequence[dict]) -> str:
    """Each XLA_FLAGS setting's µs per update against XLA's defaults on the same learner, members and
    precision (speed-up > 1: faster than the defaults)."""
    defaults = sorted((r for r in rows if r["xla_flags"] == DEFAULTS),
                      key=lambda r: r.get("label", "").startswith("XLA_FLAGS"))
    base = {_key(r): r["us_per_update"] for r in defaults}  # the flags job's own defaults row where it has one
    lines = []
    for r in sorted((r for r in rows if r["xla_flags"] != DEFAULTS), key=lambda r: (r["xla_flags"], *_key(r))):
        ref = base.get(_key(r))
        lines.append((f"`{r['xla_flags']}`", r["algo"], r["members"], r["precision"], _us(r["us_per_update"]),
                      "—" if ref is None else _us(ref), "—" if ref is None else f"{ref / r['us_per_update']:.2f}x"))
    return _table(("XLA_FLAGS", "learner", "members", "precision", "µs per update", "defaults µs", "speed-up"), lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", type=pathlib.Path)
    a = p.parse_args()
    try:
        rows = load(a.files)
    except ValueError as err:
        p.error(str(err))
    if not rows:
        p.error("no timed rows in these files")
    tables = [t for t in (timing_table(rows), steps_table(rows), flags_table(rows)) if len(t.splitlines()) > 2]
    print("\n\n".join([rows[0]["device_kind"], *tables]))  # a table without rows (no trace, no flags) is left out


if __name__ == "__main__":
    main()
