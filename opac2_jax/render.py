"""`python -m opac2_jax.render`: the command-line entry point of `opac2_jax.report.render`."""

import sys

from opac2_jax.report.render import main

if __name__ == "__main__":
    sys.exit(main())
