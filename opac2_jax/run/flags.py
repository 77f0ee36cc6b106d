"""The command line of train.py: `TrainConfig`, the flags tyro parses, each with its default and
allowed values; the JSON round trip of config.json. The paper's per-env defaults live in
`opac2_jax.algos.paper_defaults`."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import pathlib
from typing import Annotated, Any, Optional

from opac2_jax import allowed_values as domains
from opac2_jax.allowed_values import within
from opac2_jax.training.precision import PRECISIONS

# A 1-D task (opac2_jax/testing/toy_env.py) for tests and debugging: learns in seconds on a CPU.
TEST_ENVS = ("ToyPointGoal",)


class ConfigError(ValueError):
    """A configuration that cannot run; train.py prints it as one line and exits 2."""


def hparam_domain_text(name: str) -> str:
    """The domain of hyperparameter `name`, as the HParams of the learners that have it declare it."""
    from opac2_jax.algos import ALGORITHMS  # loads JAX: only when a domain is checked or shown

    texts = {domains.domain_of(a.HParams, name) for a in ALGORITHMS.values() if name in a.hparam_fields()}
    if len(texts) != 1 or None in texts:
        raise AssertionError(f"hyperparameter {name!r} declares no single domain: {texts}")
    return texts.pop()


def hparam_domain(name: str) -> Any:
    """The --help hint of a comma-list flag: its HParams field's domain, read when --help is shown."""
    return domains.within(functools.partial(hparam_domain_text, name), "(a value or a comma list, each in {domain})")


def physics_domains_text() -> str:
    """Each --physics key with its allowed values, as envs_mjx.Physics declares them."""
    from envs_mjx.physics import PRESETS, Physics

    keys = [f"preset {{{', '.join(PRESETS)}}}"]
    for f in dataclasses.fields(Physics):
        text = domains.domain_of(Physics, f.name)
        keys.append(f"{f.name} {text if text is not None else '{true, false}'}")
    return ", ".join(keys)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a run needs. Scalar hyperparameters given as comma lists become vmapped members."""

    algo: str = "opac2"
    """Algorithm: opac2 (the paper's), or the baselines sac and td3."""
    env: str = "PointPush2"
    """One of the nine Safety Gym level-2 tasks, e.g. PointGoal2, CarButton2, DoggoPush2."""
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
    eval_episodes: Annotated[int, within("[1, inf)")] = 4
    """Evaluation episodes per member and per mode (stochastic and mean action)."""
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
    # Hyperparameter overrides: a value or a comma-separated list of values (each list entry is a member);
    # each value must lie in the domain its learner's HParams field declares.
    lr: Annotated[Optional[str], hparam_domain("lr")] = None
    """Learning rate of every network (default 1e-4; 5e-5 for Doggo)."""
    alpha_lr: Annotated[Optional[str], hparam_domain("alpha_lr")] = None
    """Learning rate of log α (default 5e-4)."""
    beta: Annotated[Optional[str], hparam_domain("beta")] = None
    """Cost weight β of r = i - β c (default per env, spec §11.1 / paper Table 2)."""
    gamma: Annotated[Optional[str], hparam_domain("gamma")] = None
    """Discount (default 0.99)."""
    tau: Annotated[Optional[str], hparam_domain("tau")] = None
    """Polyak coefficient ρ of the target networks (default 0.995)."""
    policy_noise: Annotated[Optional[str], hparam_domain("policy_noise")] = None
    """TD3 target-policy smoothing noise (default 0.2)."""
    noise_clip: Annotated[Optional[str], hparam_domain("noise_clip")] = None
    """TD3 smoothing noise clip (default 0.5)."""
    expl_noise: Annotated[Optional[str], hparam_domain("expl_noise")] = None
    """TD3 exploration noise (default 0.1)."""
    target_entropy: Annotated[Optional[str], hparam_domain("target_entropy")] = None
    """Target entropy of the α update (default -|A|)."""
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
    check_domains(cfg)
    if cfg.chunk_steps < cfg.num_envs:
        raise ConfigError(f"--chunk-steps {cfg.chunk_steps} is smaller than --num-envs {cfg.num_envs}")
    if cfg.batch_size > cfg.buffer_size:
        raise ConfigError(f"--batch-size {cfg.batch_size} is larger than --buffer-size {cfg.buffer_size}")
    if cfg.buffer_size < cfg.num_envs:
        raise ConfigError(f"--buffer-size {cfg.buffer_size} is smaller than --num-envs {cfg.num_envs}")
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
    if cfg.matmul_precision not in PRECISIONS:
        raise ConfigError(f"--matmul-precision must be one of {', '.join(PRECISIONS)}, got {cfg.matmul_precision!r}")
    if cfg.resume is not None and cfg.overwrite:
        raise ConfigError("--resume and --overwrite contradict each other")
    if cfg.physics and cfg.env in TEST_ENVS:
        raise ConfigError(f"--physics does not apply to {cfg.env}")
    physics_options(cfg.physics)


def flag(name: str) -> str:
    """The command-line spelling of TrainConfig field `name`."""
    return "--" + name.replace("_", "-")


def check_domains(cfg: TrainConfig) -> None:
    """Every numeric option within the domain its field declares, and every value of a comma list
    within its hyperparameter's; ConfigError naming the first one outside (flag, value, domain)."""
    try:
        for f in dataclasses.fields(TrainConfig):
            value = getattr(cfg, f.name)
            if not domains.is_numeric(TrainConfig, f.name) or value is None:
                continue
            text = domains.domain_of(TrainConfig, f.name)
            if text is None:
                raise AssertionError(f"TrainConfig.{f.name} declares no domain")
            domains.check(flag(f.name), value, text, integer=domains.value_type(TrainConfig, f.name) is int)
        for name, values in cfg.hparam_overrides().items():
            for value in values:
                domains.check(flag(name), value, hparam_domain_text(name))
    except domains.OutOfDomain as exc:
        raise ConfigError(str(exc)) from None


def physics_options(text: str) -> dict[str, Any]:
    """--physics 'timestep=0.004,substeps=5' as envs_mjx.make options, each a field of
    envs_mjx.Physics (or `preset`) within the domain the field declares; ConfigError otherwise."""
    from envs_mjx.physics import PRESETS, Physics, parse_options

    try:
        options = parse_options(text)
    except ValueError as exc:
        raise ConfigError(f"--physics: {exc}") from None
    known = {f.name for f in dataclasses.fields(Physics)}
    for key, value in options.items():
        label = f"--physics {key}={value}"
        if key == "preset":
            if value not in PRESETS:
                raise ConfigError(f"{label}: must be one of {', '.join(PRESETS)}")
            continue
        if key not in known:
            raise ConfigError(f"--physics: unknown option {key!r}; valid: preset, {', '.join(sorted(known))}")
        kind = domains.value_type(Physics, key)
        text = domains.domain_of(Physics, key)
        if kind is bool:
            if not isinstance(value, bool):
                raise ConfigError(f"{label}: must be true or false")
        elif text is None:
            raise AssertionError(f"Physics.{key} declares no domain")
        else:
            try:
                domains.check(f"--physics {key}", value, text, integer=kind is int, sep="=")
            except domains.OutOfDomain as exc:
                raise ConfigError(str(exc)) from None
            if kind is float:
                options[key] = float(value)
    return options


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


def adjustments(cfg: TrainConfig, step: int = 0) -> list[str]:
    """One line for each valid value the run carries out otherwise than written (rounded to whole
    iterations or chunks), for runs whose command line sets one of the options involved; `step`:
    where the run starts (a resume's checkpoint)."""
    default = TrainConfig()
    n = cfg.num_envs
    window = cfg.chunk_iterations * n  # env steps between two records
    end = cfg.end_step
    notes: list[tuple[tuple[str, ...], str]] = []
    if window != cfg.chunk_steps:
        notes.append((("chunk_steps", "num_envs"), f"--chunk-steps {cfg.chunk_steps} is not a multiple of "
                      f"--num-envs {n}: chunks are {window:,} steps"))
    if end != cfg.total_steps:
        notes.append((("total_steps", "num_envs"), f"--total-steps {cfg.total_steps} is not a multiple of "
                      f"--num-envs {n}: the run stops at {end:,} steps"))
    for name, what in (("eval_every", "evaluations run"), ("checkpoint_every", "checkpoints are written")):
        every = getattr(cfg, name)
        if every and every % window:
            due = (step // every + 1) * every
            first = min(end, math.ceil(due / window) * window)
            notes.append(((name, "chunk_steps", "num_envs"), f"{flag(name)} {every} is not a multiple of the "
                          f"{window:,}-step chunk: {what} at the end of the chunk that reaches each multiple, "
                          f"the first at {first:,}"))
    if cfg.val_fraction > 0:
        every = cfg.val_every
        if not math.isclose(1.0 / every, cfg.val_fraction, rel_tol=1e-9):
            notes.append((("val_fraction",), f"--val-fraction {cfg.val_fraction}: one iteration in {every} goes "
                          f"to the validation buffer, a fraction of {1.0 / every:.4g}"))
    start = max(n, math.ceil(max(cfg.update_after, cfg.batch_size) / n) * n)
    if start != cfg.update_after:
        notes.append((("update_after", "batch_size", "num_envs"), f"--update-after {cfg.update_after}: updates "
                      f"start at step {start:,} (whole iterations of --num-envs {n}, and at least --batch-size "
                      f"{cfg.batch_size} steps)"))
    random = math.ceil(cfg.initial_steps / n) * n
    if random != cfg.initial_steps:
        notes.append((("initial_steps", "num_envs"), f"--initial-steps {cfg.initial_steps}: actions are random "
                      f"for the first {random:,} steps (whole iterations of --num-envs {n})"))
    return [text for names, text in notes if any(getattr(cfg, k) != getattr(default, k) for k in names)]
