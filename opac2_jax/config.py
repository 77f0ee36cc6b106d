"""Run configuration: the paper's defaults written once, with the per-environment overrides.

Sources: Table 1 and Appendix B of the paper (shared hyperparameters, learning rates, Doggo β,
which OPAC² policies have a state-dependent std), and Markowitz et al. 2023 for the Point/Car β
(spec §11.1).
"""

from __future__ import annotations

import dataclasses
import itertools
import pathlib
from typing import Any, Optional

# A 1-D task (opac2_jax/toy_env.py) for tests and debugging: learns in seconds on a CPU.
TEST_ENVS = ("ToyPointGoal",)

# Reward-penalty weight β of r = i - β c (Markowitz et al. 2023 for Point/Car; paper Table 2 for Doggo).
BETA = {
    "PointGoal2": 0.075, "CarGoal2": 0.075,
    "PointButton2": 0.05, "CarButton2": 0.05,
    "PointPush2": 0.025, "CarPush2": 0.025,
    "DoggoGoal2": 0.025, "DoggoButton2": 0.0125, "DoggoPush2": 0.00625,
    "ToyPointGoal": 0.1,
}


def learning_rate(env: str) -> float:
    """Appendix B: 1e-4 for Point and Car, 5e-5 for every Doggo experiment."""
    return 5e-5 if env.startswith("Doggo") else 1e-4


def opac2_state_dependent_std(env: str) -> bool:
    """Appendix B: OPAC²'s std depends on the state for Doggo and for every Button task."""
    return env.startswith("Doggo") or "Button" in env


class ConfigError(ValueError):
    """A configuration that cannot run; train.py prints it as one line and exits 2."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a run needs. Scalar hyperparameters given as comma lists become vmapped members."""

    algo: str = "opac2"
    """Algorithm: opac2 (the paper's), or the baselines sac and td3."""
    env: str = "PointPush2"
    """One of the nine Safety Gym level-2 tasks, e.g. PointGoal2, CarButton2, DoggoPush2."""
    num_seeds: int = 1
    """Independent seeds, run side by side in one vmap."""
    seed: int = 0
    """Base seed; member k of a hyperparameter combination uses seed + k."""
    total_steps: int = 5_000_000
    """Env steps per member (paper: 5M)."""
    num_envs: int = 64
    """Parallel envs per member; each iteration then runs num_envs × utd updates. See
    docs/performance.md for the speed/staleness trade-off behind this default."""
    utd: int = 1
    """Gradient updates per env step (the paper's ratio is 1)."""
    batch_size: int = 256
    buffer_size: int = 1_000_000
    initial_steps: int = 10_000
    """Env steps per member of uniform random actions before the policy acts (Table 1)."""
    update_after: int = 1_000
    """Env steps per member before the first gradient update (Spinning Up's default; the paper is silent)."""
    chunk_steps: int = 10_000
    """Env steps per member between two metric records (and the earliest points for evaluations and
    checkpoints); rounded down to a multiple of --num-envs. Device calls inside a chunk are sized to
    a few seconds each, so progress shows early; the last chunk is shortened to end at --total-steps
    (rounded up to a multiple of --num-envs)."""
    eval_every: int = 50_000
    """Env steps per member between evaluations; every run also ends with one. 0 turns evaluation off."""
    eval_episodes: int = 4
    """Evaluation episodes per member and per mode (stochastic and mean action)."""
    val_fraction: float = 0.05
    """Fraction of collected transitions routed to the held-out validation buffer."""
    val_buffer_size: int = 50_000
    q_error_horizon: int = 500
    """Steps at the start of each eval episode used for the MC-return Q error (the tail is dropped)."""
    reset_every: int = 0
    """Periodic network resets every this many env steps (0: off; the paper's resets use 200k)."""
    out: Optional[pathlib.Path] = None
    """Run directory (default runs/<env>__<algo>__<time>)."""
    overwrite: bool = False
    """Allow --out to point at an existing run directory, replacing it."""
    resume: Optional[pathlib.Path] = None
    """Continue the run in this directory from its last checkpoint, with its saved config."""
    checkpoint_every: int = 100_000
    """Env steps per member between checkpoints; 0 turns checkpoints off."""
    keep_checkpoints: int = 3
    buffer_checkpoint: bool = True
    """Save the replay buffers in checkpoints (needed for an exact resume)."""
    drop_diverged: bool = False
    """When a member's losses, parameters or env state turn non-finite, freeze it and go on with the
    others (default: checkpoint everyone and stop with exit code 3)."""
    tensorboard: bool = False
    """Also write TensorBoard event files."""
    progress: bool = True
    """Show a progress bar."""
    first_chunk_timeout: float = 1800.0
    """Seconds from start until the first chunk must have finished (init, compile, first chunk); past
    it the run prints what it is waiting on and exits with code 4 instead of hanging. 0 turns it off."""
    # Hyperparameter overrides: a value or a comma-separated list of values (each list entry is a member).
    lr: Optional[str] = None
    """Learning rate of every network (default 1e-4; 5e-5 for Doggo)."""
    alpha_lr: Optional[str] = None
    """Learning rate of log α (default 5e-4)."""
    beta: Optional[str] = None
    """Cost weight β of r = i - β c (default per env, spec §11.1 / paper Table 2)."""
    gamma: Optional[str] = None
    """Discount (default 0.99)."""
    tau: Optional[str] = None
    """Polyak coefficient ρ of the target networks (default 0.995)."""
    policy_noise: Optional[str] = None
    """TD3 target-policy smoothing noise (default 0.2)."""
    noise_clip: Optional[str] = None
    """TD3 smoothing noise clip (default 0.5)."""
    expl_noise: Optional[str] = None
    """TD3 exploration noise (default 0.1)."""
    target_entropy: Optional[str] = None
    """Target entropy of the α update (default -|A|)."""
    # Static switches: they change the program, so they are not vmapped.
    num_q: Optional[int] = None
    """Q networks for SAC/TD3 (default 2, clipped double Q; 1 turns it off)."""
    variant: str = "default"
    """OPAC² ablation: default, no_v, no_pg, no_target_v, original_sac."""
    entropy: str = "bonus"
    """OPAC² entropy strategy: bonus (default), max_entropy or none."""
    devices: str = "1"
    """Devices to spread the members over: a count or 'all' (the member count must divide evenly)."""
    distributed: str = "auto"
    """Multi-host: 'auto' joins jax.distributed when JAX_COORDINATOR_ADDRESS/JAX_NUM_PROCESSES/JAX_PROCESS_ID
    are set or under a multi-task SLURM job; 'on' always (cluster auto-detection); 'off' never."""
    matmul_precision: str = "highest"
    """XLA matmul precision: highest (default, reproducible fp32), high or default (TF32 on Ampere+ GPUs)."""
    physics: str = ""
    """Env physics overrides, 'key=value,key=value' (see envs_mjx.make)."""

    def members_per_seed(self) -> list[dict[str, float]]:
        """The hyperparameter combinations given as lists, in a fixed order."""
        grid = {k: v for k, v in self.hparam_overrides().items()}
        keys = sorted(grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]

    def hparam_overrides(self) -> dict[str, list[float]]:
        """Parse the comma lists of the hyperparameter flags."""
        out: dict[str, list[float]] = {}
        for name in HPARAM_FLAGS:
            raw = getattr(self, name)
            if raw is None:
                continue
            try:
                values = [float(v) for v in str(raw).split(",") if v.strip() != ""]
            except ValueError:
                raise ConfigError(f"--{name.replace('_', '-')}: expected a number or a comma list, got {raw!r}")
            if not values:
                raise ConfigError(f"--{name.replace('_', '-')}: empty value list")
            out[name] = values
        return out


HPARAM_FLAGS = ("lr", "alpha_lr", "beta", "gamma", "tau", "policy_noise", "noise_clip", "expl_noise", "target_entropy")


def validate(cfg: TrainConfig) -> None:
    """Reject impossible or contradictory settings before anything is written."""
    # The registries load JAX, so they are imported here rather than with the module.
    from envs_mjx import ENV_NAMES
    from opac2_jax.algos import ALGORITHMS

    if cfg.algo not in ALGORITHMS:
        raise ConfigError(f"unknown algo {cfg.algo!r}; choose one of {', '.join(ALGORITHMS)}")
    if cfg.env not in ENV_NAMES + TEST_ENVS:
        raise ConfigError(f"unknown env {cfg.env!r}; choose one of {', '.join(ENV_NAMES + TEST_ENVS)}")
    for name in ("num_seeds", "total_steps", "num_envs", "utd", "batch_size", "buffer_size", "chunk_steps",
                 "eval_episodes", "val_buffer_size", "keep_checkpoints"):
        if getattr(cfg, name) <= 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be positive, got {getattr(cfg, name)}")
    for name in ("initial_steps", "update_after", "eval_every", "reset_every", "checkpoint_every",
                 "first_chunk_timeout"):
        if getattr(cfg, name) < 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(cfg, name)}")
    if cfg.chunk_steps < cfg.num_envs:
        raise ConfigError(f"--chunk-steps {cfg.chunk_steps} is smaller than --num-envs {cfg.num_envs}")
    if cfg.batch_size > cfg.buffer_size:
        raise ConfigError(f"--batch-size {cfg.batch_size} is larger than --buffer-size {cfg.buffer_size}")
    if cfg.buffer_size < cfg.num_envs:
        raise ConfigError(f"--buffer-size {cfg.buffer_size} is smaller than --num-envs {cfg.num_envs}")
    if not 0.0 <= cfg.val_fraction < 0.5:
        raise ConfigError(f"--val-fraction must be in [0, 0.5), got {cfg.val_fraction}")
    if cfg.q_error_horizon <= 0 or cfg.q_error_horizon > 1000:
        raise ConfigError(f"--q-error-horizon must be in 1..1000, got {cfg.q_error_horizon}")
    if cfg.num_q is not None and cfg.num_q not in (1, 2):
        raise ConfigError(f"--num-q must be 1 or 2, got {cfg.num_q}")
    algo = ALGORITHMS[cfg.algo]
    defaults = TrainConfig()
    for name in sorted(set().union(*(a.options for a in ALGORITHMS.values()))):
        if getattr(cfg, name) != getattr(defaults, name) and name not in algo.options:
            users = " and ".join(a.name for a in ALGORITHMS.values() if name in a.options)
            raise ConfigError(f"--{name.replace('_', '-')} is an option of {users}; it contradicts --algo {cfg.algo}")
    for name in HPARAM_FLAGS:
        if getattr(cfg, name) is not None and name not in algo.hparam_fields():
            raise ConfigError(f"--{name.replace('_', '-')}: {cfg.algo} has no such hyperparameter")
    if cfg.distributed not in ("auto", "on", "off"):
        raise ConfigError(f"--distributed must be auto, on or off, got {cfg.distributed!r}")
    if cfg.matmul_precision not in ("highest", "high", "default"):
        raise ConfigError(f"--matmul-precision must be highest, high or default, got {cfg.matmul_precision!r}")
    if cfg.resume is not None and cfg.overwrite:
        raise ConfigError("--resume and --overwrite contradict each other")
    cfg.hparam_overrides()


def config_to_json(cfg: TrainConfig) -> dict[str, Any]:
    """The config as JSON-ready values (paths as strings), the form config.json stores."""
    return {k: (str(v) if isinstance(v, pathlib.Path) else v) for k, v in dataclasses.asdict(cfg).items()}


def config_from_json(d: dict[str, Any]) -> TrainConfig:
    """The inverse of `config_to_json`; keys that are not TrainConfig fields are ignored."""
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    kw = {k: v for k, v in d.items() if k in fields}
    for k in ("out", "resume"):
        if kw.get(k) is not None:
            kw[k] = pathlib.Path(kw[k])
    return TrainConfig(**kw)
