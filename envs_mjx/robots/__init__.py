"""Robot definitions: each is an MJCF file plus a small `Robot` record saying how to place it."""
