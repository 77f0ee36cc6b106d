"""Reading finished runs: the scores' statistics and tables, plots and rendered episodes (no JAX
needed except for rendering)."""
