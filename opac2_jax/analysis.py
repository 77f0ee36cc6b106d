"""`python -m opac2_jax.analysis`: the command-line entry point of `opac2_jax.report.tables`."""

import sys

from opac2_jax.report.tables import main

if __name__ == "__main__":
    sys.exit(main())
