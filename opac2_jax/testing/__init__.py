"""Test support shipped with the library: a toy task that learns in seconds on a CPU (train.py's
`--env ToyPointGoal`) and a minimal rollout trainer for learning tests. Not for results."""
