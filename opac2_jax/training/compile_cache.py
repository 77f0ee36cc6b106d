"""train.py's compilation cache under its old name: the setup lives in `envs_mjx.compile_cache`,
below both the env adapters and the trainer, which share its folder."""

from envs_mjx.compile_cache import (AUTO, ENV, MAX_SIZE, OFF, SETTINGS, CacheDirError, choose, default_dir,
                                    enable)

__all__ = ["AUTO", "ENV", "MAX_SIZE", "OFF", "SETTINGS", "CacheDirError", "choose", "default_dir", "enable"]
