"""Declarative sweeps: one TOML file per figure of the paper, run with `python -m sweeps.run FILE`."""
