"""The refusal of a configuration that cannot run, defined here so every layer that refuses one (the
device layout, the cluster, the flags) raises the same error without importing the layer above it;
`opac2_jax.run.flags` re-exports it, and train.py prints it as one line with exit code 2."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration that cannot run; train.py prints it as one line and exits 2."""
