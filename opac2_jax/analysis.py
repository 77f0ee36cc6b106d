"""`python -m opac2_jax.analysis`: the command-line entry point of `opac2_jax.report.tables`, and of
`opac2_jax.report.ledger` as `python -m opac2_jax.analysis ledger RESULTS_DIR` (a run folder
named `ledger` is given as `./ledger`)."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from opac2_jax.report import ledger, tables


def main(argv: Sequence[str] | None = None) -> int:
    """The ledger where the first argument is `ledger`, the tables otherwise."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == [ledger.COMMAND]:
        return ledger.main(args[1:])
    return tables.main(args)


if __name__ == "__main__":
    sys.exit(main())
