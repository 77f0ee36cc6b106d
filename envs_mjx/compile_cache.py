"""Where train.py and the env adapters keep their compiled XLA programs between runs (JAX's
persistent compilation cache), so that a second start-up of the same programs loads them in seconds
instead of compiling again. It lives in envs_mjx, the package below both: `envs_mjx.gym` turns it
on for a Gymnasium process, train.py's start-up for a run (`opac2_jax.training.compile_cache` is
its old name).

The folder, first match wins: `--compile-cache PATH|off`; `$OPAC2_JAX_CACHE_DIR` (empty or `off`:
no cache); JAX's own `JAX_COMPILATION_CACHE_DIR`, left to JAX with its own settings; else
`$XDG_CACHE_HOME/opac2-jax/xla`, by default `~/.cache/opac2-jax/xla`."""

from __future__ import annotations

import importlib.util
import os
import pathlib
from typing import Mapping, Optional

ENV = "OPAC2_JAX_CACHE_DIR"
AUTO, OFF = "auto", "off"
# What a cache entry must be worth: programs that compile faster than this are not written (the
# chunk and the evaluation take from seconds (the toy task on a CPU) to minutes). No size floor.
# At most 8 GiB on disk, least recently used entries evicted first (JAX needs filelock for that cap,
# and without it fails every cache read, so the cap is set only where filelock imports). Each is
# applied unless the environment sets JAX's variable of that name.
SETTINGS = {"jax_persistent_cache_min_compile_time_secs": 1.0,
            "jax_persistent_cache_min_entry_size_bytes": -1}
MAX_SIZE = ("jax_compilation_cache_max_size", 8 * 2**30)


class CacheDirError(ValueError):
    """A cache folder named by the flag or the environment variable that cannot be used."""


def default_dir(environ: Mapping[str, str] = os.environ) -> pathlib.Path:
    """The user's cache folder for this project: $XDG_CACHE_HOME/opac2-jax/xla or ~/.cache/opac2-jax/xla."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(environ.get("HOME") or os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "opac2-jax" / "xla"


def choose(flag: str = AUTO, environ: Mapping[str, str] = os.environ) -> tuple[Optional[pathlib.Path], str]:
    """(the folder, or None for no cache; what chose it), in the order of the module's docstring."""
    if flag != AUTO:
        return (None, "--compile-cache off") if flag.strip() in ("", OFF) else \
            (pathlib.Path(flag).expanduser(), "--compile-cache")
    if ENV in environ:
        value = environ[ENV].strip()
        return (None, f"{ENV}={value!r}") if value in ("", OFF) else (pathlib.Path(value).expanduser(), ENV)
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return pathlib.Path(environ["JAX_COMPILATION_CACHE_DIR"]), "JAX_COMPILATION_CACHE_DIR"
    return default_dir(environ), "default"


def _writable(folder: pathlib.Path) -> Optional[str]:
    """None if `folder` exists (created here if need be) and takes files, else why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write_test.{os.getpid()}"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def enable(flag: str = AUTO) -> str:
    """Point JAX's persistent cache at the chosen folder, or turn it off; call it before the first
    compile of the process (JAX fixes its cache then). Returns where the cache is, for the start-up
    line. CacheDirError for a folder the flag or $OPAC2_JAX_CACHE_DIR names that cannot be written;
    an unwritable default folder only turns the cache off."""
    import jax

    folder, source = choose(flag)
    if folder is None:
        jax.config.update("jax_enable_compilation_cache", False)
        return f"off ({source})"
    if source == "JAX_COMPILATION_CACHE_DIR":
        return f"{folder} (JAX_COMPILATION_CACHE_DIR)"
    problem = _writable(folder)
    if problem is not None:
        if source != "default":
            named = f"{ENV}={folder}" if source == ENV else f"{source} {folder}"
            raise CacheDirError(f"{named}: the compilation cache folder is not writable: {problem}")
        jax.config.update("jax_enable_compilation_cache", False)
        return f"off ({folder} is not writable: {problem})"
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    settings = dict(SETTINGS)
    if importlib.util.find_spec("filelock") is not None:
        settings[MAX_SIZE[0]] = MAX_SIZE[1]
    for name, value in settings.items():
        if name.upper() not in os.environ:
            jax.config.update(name, value)
    return str(folder)
