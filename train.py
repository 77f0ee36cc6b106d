"""Train OPAC², SAC or TD3 on a Safety Gym level-2 task: `python train.py --algo opac2 --env PointPush2 --num-seeds 5`."""

from __future__ import annotations

import sys

import tyro

from opac2_jax.config import ConfigError, TrainConfig


def main(argv: list[str] | None = None) -> int:
    cfg = tyro.cli(TrainConfig, args=argv, description=__doc__)
    from opac2_jax.runner import run
    try:
        run(cfg)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FloatingPointError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
