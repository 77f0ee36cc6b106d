"""Every check of a command line before anything is built: names, domains, contradictions, the
--physics string and which tasks can share one program. Each refusal is a `ConfigError` of one line.

Two passes, each made once: `command_line` (the flags a command line runs, --resume's saved ones
merged, every domain and plain contradiction; no registry, so no JAX) and `against_registries`
(the names of tasks, learners and their options, --physics; these import the registries, so JAX).
train.py claims the run folder between the two, so a refused folder costs about a second."""

from __future__ import annotations

import dataclasses
from typing import Any

from opac2_jax import allowed_values as domains
from opac2_jax.run import resume
from opac2_jax.run.flags import HPARAM_FLAGS, TEST_ENVS, ConfigError, TrainConfig, flag, hparam_domain_text
from opac2_jax.training import precision
from opac2_jax.training.distributed import process_index_from_env


def task_names(cfg: TrainConfig) -> tuple[str, ...]:
    """The tasks of --env: one name, or a comma list trained in one program."""
    return cfg.task_names()


def check_packable(names: tuple[str, ...]) -> None:
    """Tasks share one program only with one action size (the networks' outputs): Point and Car (2)
    together, Doggo's (12) apart; the toy tasks (1) with each other."""
    import envs_mjx

    sizes = {n: 1 if n in TEST_ENVS else envs_mjx.action_size(n) for n in names}
    if len(set(sizes.values())) > 1:
        listed = ", ".join(f"{n} {s}" for n, s in sizes.items())
        raise ConfigError(f"--env {','.join(names)}: tasks in one program must share the action size ({listed})")


def _launch_index(mode: str) -> int | None:
    """This process's index as its launcher names it, before --resume's saved --distributed is read:
    the launcher's rank variables where any is set (the saved run may have said 'on'), else `mode`'s."""
    if mode == "off":
        return 0
    ranked = process_index_from_env("on")
    return ranked if ranked is not None else process_index_from_env(mode)


def command_line(cli: TrainConfig) -> TrainConfig:
    """The flags a command line runs (the saved ones for --resume), checked as far as no registry is
    needed: domains and plain contradictions, before JAX is imported. For --resume a folder another
    run writes is refused first, then the command line's own values, before the resume merges them."""
    if cli.resume is not None:
        resume.refuse_busy(cli.resume, _launch_index(cli.distributed))
        check_domains(cli)
        if cli.overwrite:
            raise ConfigError("--resume and --overwrite contradict each other")
        cli = resume.merge(cli)
    check_flags(cli)
    return cli


def check_flags(cfg: TrainConfig) -> None:
    """The checks that need no registry (so no JAX): every domain and the contradictions between
    plain flags; train.py makes them before anything heavy is imported."""
    check_domains(cfg)
    if cfg.chunk_steps < cfg.num_envs:
        raise ConfigError(f"--chunk-steps {cfg.chunk_steps} is smaller than --num-envs {cfg.num_envs}")
    if cfg.batch_size > cfg.buffer_size:
        raise ConfigError(f"--batch-size {cfg.batch_size} is larger than --buffer-size {cfg.buffer_size}")
    if cfg.buffer_size < cfg.num_envs:
        raise ConfigError(f"--buffer-size {cfg.buffer_size} is smaller than --num-envs {cfg.num_envs}")
    if cfg.distributed not in ("auto", "on", "off"):
        raise ConfigError(f"--distributed must be auto, on or off, got {cfg.distributed!r}")
    if cfg.eval_mode not in ("auto", "lanes", "separate"):
        raise ConfigError(f"--eval-mode must be auto, lanes or separate, got {cfg.eval_mode!r}")
    try:
        precision.resolve(cfg.matmul_precision)
    except precision.PrecisionError as exc:
        raise ConfigError(str(exc)) from None
    if cfg.resume is not None and cfg.overwrite:
        raise ConfigError("--resume and --overwrite contradict each other")
    names = cfg.task_names()
    if len(set(names)) != len(names):
        raise ConfigError(f"--env {cfg.env}: a task is named twice")


def validate(cfg: TrainConfig) -> None:
    """Reject impossible or contradictory settings before anything is written: both passes."""
    check_flags(cfg)
    against_registries(cfg)


def against_registries(cfg: TrainConfig) -> dict[str, Any]:
    """The checks that need the registries of tasks and learners (which load JAX): the names, the
    switches and hyperparameter flags of the chosen learner, --physics. Returns the --physics
    options as envs_mjx.make takes them, so they are parsed once."""
    from envs_mjx import ENV_NAMES
    from opac2_jax.algos import ALGORITHMS

    if cfg.algo not in ALGORITHMS:
        raise ConfigError(f"unknown algo {cfg.algo!r}; choose one of {', '.join(ALGORITHMS)}")
    names = cfg.task_names()
    for name in names:
        if name not in ENV_NAMES + tuple(TEST_ENVS):
            raise ConfigError(f"unknown env {name!r}; choose one of {', '.join(ENV_NAMES + tuple(TEST_ENVS))}")
    if len(names) > 1:
        check_packable(names)
    algo = ALGORITHMS[cfg.algo]
    defaults = TrainConfig()
    for name in sorted(set().union(*(a.options for a in ALGORITHMS.values()))):
        if getattr(cfg, name) != getattr(defaults, name) and name not in algo.options:
            users = " and ".join(a.name for a in ALGORITHMS.values() if name in a.options)
            raise ConfigError(f"--{name.replace('_', '-')} is an option of {users}; it contradicts --algo {cfg.algo}")
    for name in HPARAM_FLAGS:
        if getattr(cfg, name) is not None and name not in algo.hparam_fields():
            raise ConfigError(f"--{name.replace('_', '-')}: {cfg.algo} has no such hyperparameter")
    if cfg.physics and any(name in TEST_ENVS for name in names):
        raise ConfigError(f"--physics does not apply to {', '.join(n for n in names if n in TEST_ENVS)}")
    return physics_options(cfg.physics)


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
