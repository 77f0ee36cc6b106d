"""`python -m opac2_jax.plot`: the command-line entry point of `opac2_jax.report.plot`."""

import sys

from opac2_jax.report.plot import main

if __name__ == "__main__":
    sys.exit(main())
