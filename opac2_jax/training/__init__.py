"""Training on the device: the jitted loop program, evaluation, sharding, checkpoints, and the host
driver that calls them chunk by chunk."""
