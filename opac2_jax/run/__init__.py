"""From a command line to a running job: the flags, the resolved plan, the run folder, the console,
stop signals and the start-up watchdog. Light to import: nothing here loads JAX at import time."""
