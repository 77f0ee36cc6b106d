"""The command line of train.py: `TrainConfig`, the flags tyro parses, each with its default and
allowed values; the JSON round trip of config.json. The paper's per-env defaults live in
`opac2_jax.algos.paper_defaults`."""

from __future__ import annotations

import dataclasses
import itertools
import math
import pathlib
from typing import Annotated, Any, Optional

from opac2_jax import allowed_values as domains
from opac2_jax import hyperparameters
from opac2_jax.allowed_values import Within, within
from opac2_jax.training.config_error import ConfigError  # re-exported: its old home

# 1-D tasks (opac2_jax/testing/toy_env.py) for tests and debugging: they learn in seconds on a CPU.
# Each name gives the toy's extra observations: the wide one packs with the plain one into one program
# of two observation widths, as Safety Gym tasks of one action size do.
TEST_ENVS = {"ToyPointGoal": 0, "ToyPointGoalWide": 2}


def hparam_domain_text(name: str) -> str:
    """The domain of hyperparameter `name`, as `opac2_jax.hyperparameters` declares it."""
    return hyperparameters.TABLE[name].domain


def physics_domains_text() -> str:
    """Each --physics key with its allowed values, as envs_mjx.Physics declares them."""
    from envs_mjx.physics import PRESETS, Physics

    keys = [f"preset {{{', '.join(PRESETS)}}}"]
    for f in dataclasses.fields(Physics):
        text = domains.domain_of(Physics, f.name)
        keys.append(f"{f.name} {text if text is not None else '{true, false}'}")
    return ", ".join(keys)


@dataclasses.dataclass(frozen=True)
class _Flags:
    """Everything a run needs but the hyperparameters, whose flags `TrainConfig` adds from
    `opac2_jax.hyperparameters`."""

    algo: str = "opac2"
    """Algorithm: opac2 (the paper's), or the baselines sac and td3."""
    env: str = "PointPush2"
    """One of the nine Safety Gym level-2 tasks, e.g. PointGoal2, CarButton2, DoggoPush2; or a comma list
    of tasks with one action size (PointGoal2,PointButton2,PointPush2), trained in one program."""
    num_seeds: Annotated[int, within("[1, inf)")] = 1
    """Independent seeds, run side by side in one vmap."""
    seed: Annotated[int, within("[0, 4294967295]")] = 0
    """Base seed; member k of a hyperparameter combination uses seed + k."""
    total_steps: Annotated[int, within("[1, inf)")] = 5_000_000
    """Env steps per member (paper: 5M)."""
    num_envs: Annotated[int, within("[1, inf)")] = 64
    """Parallel envs per member; each iteration then runs num_envs × utd updates. See
    docs/performance.md for the speed/staleness trade-off behind this default."""
    utd: Annotated[int, within("[1, inf)")] = 1
    """Gradient updates per env step (the paper's ratio is 1)."""
    batch_size: Annotated[int, within("[1, inf)")] = 256
    """Transitions per gradient update (at most --buffer-size)."""
    buffer_size: Annotated[int, within("[1, inf)")] = 1_000_000
    """Replay buffer capacity per member, in transitions."""
    initial_steps: Annotated[int, within("[0, inf)")] = 10_000
    """Env steps per member of uniform random actions before the policy acts (Table 1); 0: the policy
    acts from the first step."""
    update_after: Annotated[int, within("[0, inf)")] = 1_000
    """Env steps per member before the first gradient update (Spinning Up's default; the paper is
    silent); updates wait at least until --batch-size transitions are stored, so 0 means as soon as that."""
    chunk_steps: Annotated[int, within("[1, inf)")] = 10_000
    """Env steps per member between two metric records (and the earliest points for evaluations and
    checkpoints); rounded down to a multiple of --num-envs. Device calls inside a chunk are sized to
    a few seconds each, so progress shows early; the last chunk is shortened to end at --total-steps
    (rounded up to a multiple of --num-envs)."""
    eval_every: Annotated[int, within("[0, inf)")] = 50_000
    """Env steps per member between evaluations; every run also ends with one. 0 turns evaluation off."""
    episode_length: Annotated[Optional[int], within("[1, inf)")] = None
    """Env steps of an episode, in training and evaluation (default: the task's, Safety Gym's 1,000).
    A shorter episode is for quick and debugging runs: a run with another length is not the paper's
    experiment, and the results ledger leaves it out of Fig. 2's cells."""
    eval_episodes: Annotated[int, within("[1, inf)")] = 4
    """Evaluation episodes per member and per mode (stochastic and mean action)."""
    eval_mode: str = "auto"
    """How evaluation episodes are played: lanes (inside the training iterations' env calls, on a
    snapshot of the members; the records come episode_length iterations later), separate (a rollout
    of their own at each evaluation point), or auto: lanes on a GPU, separate elsewhere."""
    val_fraction: Annotated[float, within("[0, 0.5)")] = 0.05
    """Fraction of collected transitions routed to the held-out validation buffer (every
    round(1 / fraction)-th iteration); 0 turns the validation buffer off."""
    val_buffer_size: Annotated[int, within("[1, inf)")] = 50_000
    """Validation buffer capacity per member, in transitions."""
    q_error_horizon: Annotated[int, within("[1, 1000]")] = 500
    """Steps at the start of each eval episode used for the MC-return Q error (the tail is dropped)."""
    reset_every: Annotated[int, within("[0, inf)")] = 0
    """Periodic network resets every this many env steps (0: off; the paper's resets use 200k)."""
    out: Optional[pathlib.Path] = None
    """Run directory (default runs/<env>__<algo>__<time>)."""
    overwrite: bool = False
    """Allow --out to point at an existing run directory, replacing it."""
    resume: Optional[pathlib.Path] = None
    """Continue the run in this directory from its last checkpoint, with its saved config."""
    checkpoint_every: Annotated[int, within("[0, inf)")] = 100_000
    """Env steps per member between checkpoints; 0 turns checkpoints off."""
    keep_checkpoints: Annotated[int, within("[1, inf)")] = 3
    """How many of the latest checkpoints are kept."""
    buffer_checkpoint: bool = True
    """Save the replay buffers in checkpoints (needed for an exact resume)."""
    drop_diverged: bool = False
    """When a member's losses, parameters or env state turn non-finite, freeze it and go on with the
    others (default: checkpoint everyone and stop with exit code 3)."""
    tensorboard: bool = False
    """Also write TensorBoard event files."""
    progress: bool = True
    """Show a progress bar."""
    first_chunk_timeout: Annotated[float, within("[0, inf)")] = 1800.0
    """Seconds from start until the first chunk must have finished (init, compile, first chunk); past
    it the run prints what it is waiting on and exits with code 4 instead of hanging. 0 turns it off."""
    # Static switches: they change the program, so they are not vmapped.
    num_q: Annotated[Optional[int], within("{1, 2}")] = None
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
    """Matmul precision of the networks (the physics stays fp32): highest (default, reproducible fp32),
    tf32 (TF32 inputs, fp32 accumulation; NVIDIA GPUs from Ampere on), bf16 (bf16 inputs, fp32
    accumulation, fp32 parameters and optimizer state), or XLA's hints high and default (TF32 on
    Ampere+ GPUs, fp32 on the CPU). tf32 and bf16 are refused where the backend would not run them as
    named: the CPU cannot run TF32 and computes bf16 matmuls in fp32."""
    compile_cache: str = "auto"
    """Folder of compiled programs kept between runs, or off. auto: $OPAC2_JAX_CACHE_DIR if set (empty
    or off: none), else JAX's JAX_COMPILATION_CACHE_DIR, else $XDG_CACHE_HOME/opac2-jax/xla
    (~/.cache/opac2-jax/xla)."""
    physics: Annotated[str, within(physics_domains_text, "(default: none; keys and their values: {domain})")] = ""
    """Env physics overrides, 'key=value,key=value' (see envs_mjx.make)."""

    @property
    def chunk_iterations(self) -> int:
        """Iterations between two records: --chunk-steps rounded down to whole iterations (at least one)."""
        return max(1, self.chunk_steps // self.num_envs)

    @property
    def end_step(self) -> int:
        """Where the run stops: --total-steps rounded up to whole iterations of --num-envs steps."""
        return math.ceil(self.total_steps / self.num_envs) * self.num_envs

    @property
    def val_every(self) -> int:
        """Every how many iterations one goes to the validation buffer (0: none)."""
        return int(round(1.0 / self.val_fraction)) if self.val_fraction > 0 else 0

    def task_names(self) -> tuple[str, ...]:
        """The tasks of --env: one name, or a comma list trained in one program."""
        return tuple(n.strip() for n in self.env.split(",") if n.strip()) or (self.env,)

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


HPARAM_FLAGS = hyperparameters.flag_names()


def _hparam_flag(h: hyperparameters.Hyperparameter) -> tuple[str, Any, Any]:
    """A comma-list flag of hyperparameter `h`: its help and domain from the table, no default (the
    learner's, or the env's, applies)."""
    import tyro

    hint = Within(h.domain, "(a value or a comma list, each in {domain})")
    return (h.name, Annotated[Optional[str], tyro.conf.arg(help=h.help, help_behavior_hint=hint)],
            dataclasses.field(default=None))


TrainConfig = dataclasses.make_dataclass(
    "TrainConfig", [_hparam_flag(hyperparameters.TABLE[n]) for n in HPARAM_FLAGS], bases=(_Flags,), frozen=True,
    namespace={"__doc__": "Everything a run needs. Scalar hyperparameters given as comma lists become vmapped "
                          "members.", "__module__": __name__})


def flag(name: str) -> str:
    """The command-line spelling of TrainConfig field `name`."""
    return "--" + name.replace("_", "-")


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


