"""A failed write into the run folder under its old name: it lives in `opac2_jax.training.write_failure`,
where the checkpointer, below the run layer, raises it too."""

from opac2_jax.training.write_failure import DEBUG_ENV, EXIT_CODE, WriteFailed, debug, error_number, reason

__all__ = ["DEBUG_ENV", "EXIT_CODE", "WriteFailed", "debug", "error_number", "reason"]
