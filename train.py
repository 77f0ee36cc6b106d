"""Train OPAC², SAC or TD3 on a Safety Gym level-2 task: `python train.py --algo opac2 --env PointPush2 --num-seeds 5`."""

from __future__ import annotations

import contextlib
import io
import sys
import traceback
import warnings

import tyro

from opac2_jax.run import write_failure
from opac2_jax.run.flags import ConfigError, TrainConfig

_BOX = "│╭╰╮╯─┃━┏┓┗┛ "


def _first_message(text: str) -> str:
    """The first content line of tyro's boxed error, so bad arguments get one readable line."""
    lines = [ln.strip(_BOX) for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not set(ln) <= set(_BOX)]
    return lines[1] if len(lines) > 1 else (lines[0] if lines else "invalid arguments")


def parse(argv: list[str] | None) -> TrainConfig:
    """tyro over TrainConfig; parse errors become ConfigError."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(TrainConfig, args=argv, description=__doc__)
    except SystemExit as exc:
        if exc.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        raise ConfigError(_first_message(captured.getvalue()))


def check(argv: list[str] | None) -> TrainConfig:
    """The config a command line runs, every value within its domain, nothing built or written;
    ConfigError for bad input (what `main` prints as one line with exit code 2)."""
    from opac2_jax.run.plan import checked_flags

    return checked_flags(parse(argv))


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done or stopped by a signal after checkpointing, 2 bad input (a run folder
    another run writes included), 3 a member diverged, 4 no first chunk in time (watchdog), 5 a
    write into the run folder failed (a full disk, a read-only or vanished folder; the last complete
    checkpoint stays resumable; OPAC2_JAX_DEBUG=1 adds the traceback), 128 + N a signal N ended
    the start-up or a second signal stopped the run (130 for Ctrl-C, 143 for SIGTERM)."""
    try:
        cfg = parse(argv)
        from opac2_jax.run.launch import run
        run(cfg)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FloatingPointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except write_failure.WriteFailed as exc:
        if write_failure.debug():
            traceback.print_exc()
        print(f"error: {exc}", file=sys.stderr, flush=True)
        # The failed write may leave an async checkpoint coroutine unawaited; its warning at exit
        # would only repeat, less clearly, what the error line says.
        warnings.filterwarnings("ignore", message=r"coroutine .* was never awaited", category=RuntimeWarning)
        return write_failure.EXIT_CODE
    return 0


if __name__ == "__main__":
    sys.exit(main())
