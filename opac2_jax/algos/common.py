"""Pieces shared by the three learners: the train state, a traced-learning-rate Adam, polyak targets.

Learning rates are hyperparameter leaves (traced arrays), so members with different learning rates
share one compiled program: Adam's moment statistics come from `optax.scale_by_adam` and the step
is scaled by the traced `lr` by hand, instead of baking the rate into the optimizer.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import optax
from flax import struct

from opac2_jax.hyperparameters import field as hparam

from opac2_jax.buffer import Transition

Params = Any

# PyTorch's Adam defaults, which the paper's implementation used.
ADAM_B1 = 0.9
ADAM_B2 = 0.999
ADAM_EPS = 1e-8

_ADAM = optax.scale_by_adam(b1=ADAM_B1, b2=ADAM_B2, eps=ADAM_EPS)


@struct.dataclass
class TrainState:
    """Everything one learner carries between updates.

    `params`, `target_params` and `opt_state` are dicts keyed by network ("pi", "q", "v"); which keys
    exist depends on the algorithm and variant. `config` and the sizes are static (not traced), so a
    compiled `update` is specialised to them; everything else vmaps over members.
    """

    params: dict[str, Params]
    target_params: dict[str, Params]
    opt_state: dict[str, Any]
    log_alpha: jax.Array
    alpha_opt_state: Any
    step: jax.Array  # int32: updates done so far
    hparams: Any
    config: Any = struct.field(pytree_node=False)
    obs_size: int = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)
    # None (no leaves), except in a program whose tasks differ in a static Config choice: then the
    # traced per-member flags that make it (OPAC²'s {"std_from_state": 0. or 1.}).
    switches: Any = None


@struct.dataclass
class EntropyHParams:
    """Traced scalar hyperparameters of the entropy-regularised learners, OPAC² and SAC (vmappable
    like seeds); defaults, domains and help in `opac2_jax.hyperparameters` (Table 1, Appendix B)."""

    lr: float = hparam("lr")
    alpha_lr: float = hparam("alpha_lr")
    beta: float = hparam("beta")
    gamma: float = hparam("gamma")
    tau: float = hparam("tau")
    target_entropy: float = hparam("target_entropy")
    init_log_alpha: float = hparam("init_log_alpha")


def as_hparams(hparams: Any) -> Any:
    """Cast every leaf of an HParams dataclass to a float32 array, so python floats and arrays both work."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), hparams)


def target_entropy(hparams: Any, action_size: int) -> jax.Array:
    """H_target: the hparam if set, else −|A| (NaN is the "unset" marker so the leaf stays vmappable)."""
    h = hparams.target_entropy
    return jnp.where(jnp.isnan(h), -float(action_size), h)


def adam_init(params: Params) -> Any:
    """Adam moments for `params`."""
    return _ADAM.init(params)


def adam_step(params: Params, grads: Params, opt_state: Any, lr: jax.Array) -> tuple[Params, Any]:
    """One Adam descent step with a traced learning rate."""
    direction, opt_state = _ADAM.update(grads, opt_state, params)
    params = jax.tree.map(lambda p, d: p - lr * d, params, direction)
    return params, opt_state


def polyak(target: Params, online: Params, tau: jax.Array) -> Params:
    """target ← τ·target + (1 − τ)·online (τ = 0.995 in Table 1: τ is the weight kept, not the step)."""
    return jax.tree.map(lambda t, o: tau * t + (1.0 - tau) * o, target, online)


STEP_SCOPE = "step_"  # the prefix of an update step's name in the compiled program's metadata


def step(name: str) -> Any:
    """A context naming one step of an update (`jax.named_scope`): the step's operations carry the
    name into the compiled program's metadata, so a profile can give each of the paper's steps its
    kernels and time (studies/trainer/update_profile.py). It changes nothing that is computed."""
    return jax.named_scope(STEP_SCOPE + name)


def learner_reward(batch: Transition, beta: jax.Array) -> jax.Array:
    """r = i − β·c: the only place cost enters learning."""
    return batch.incentive - beta * batch.cost


def not_terminal(batch: Transition) -> jax.Array:
    """1 − d with d = termination only; truncated rows still bootstrap from their real next_obs."""
    return 1.0 - batch.terminated


def nonfinite_flag(*trees: Any) -> jax.Array:
    """1.0 if any leaf of any tree holds a NaN or inf, else 0.0 (its mean over updates is a fraction).

    One reduction over the concatenated leaves, not one per leaf: on a GPU the update is bound by
    kernel launches, and this cuts OPAC²'s compiled update from 254 to 224 fusions (CPU HLO count)."""
    leaves = [jnp.ravel(x).astype(jnp.float32) for t in trees for x in jax.tree.leaves(t)]
    return 1.0 - jnp.all(jnp.isfinite(jnp.concatenate(leaves))).astype(jnp.float32)


def standard_normal(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """float32 N(0, 1) noise."""
    return jax.random.normal(key, shape, jnp.float32)


def replace_config(config: Any, **changes: Any) -> Any:
    """`dataclasses.replace` for the frozen Config classes."""
    return dataclasses.replace(config, **changes)


def squashed_gaussian_act(mean: jax.Array, log_std: jax.Array, key: jax.Array, deterministic: Any) -> jax.Array:
    """tanh(mean) when `deterministic` (a Python or traced bool), else a tanh-squashed Gaussian sample."""
    if isinstance(deterministic, bool) and deterministic:
        return jnp.tanh(mean)
    sample = jnp.tanh(mean + jnp.exp(log_std) * standard_normal(key, mean.shape))
    if isinstance(deterministic, bool):
        return sample
    return jnp.where(deterministic, jnp.tanh(mean), sample)


def q_estimates(q: jax.Array) -> dict[str, jax.Array]:
    """{"q": the min over the (num_q, B) ensemble, the value bootstrapped with}, plus "q1", "q2", … for twins."""
    out = {"q": jnp.min(q, axis=0)}
    if q.shape[0] > 1:
        out.update({f"q{i + 1}": q[i] for i in range(q.shape[0])})
    return out


def init_networks(key: jax.Array, obs_size: int, action_size: int, nets: dict[str, Any],
                  num_keys: int | None = None) -> dict[str, Params]:
    """Parameters of each flax module in `nets` ("pi" and "v" take obs, "q" takes obs and action)
    on single-row dummy inputs, the i-th module from the i-th of `num_keys` (default: one per
    module) splits of `key`, so a variant that drops a later network keeps the others' draws."""
    obs0 = jnp.zeros((1, obs_size), jnp.float32)
    act0 = jnp.zeros((1, action_size), jnp.float32)
    keys = jax.random.split(key, num_keys or len(nets))
    return {name: (net.init(k, obs0, act0) if name == "q" else net.init(k, obs0))["params"]
            for k, (name, net) in zip(keys, nets.items())}


def fresh_train_state(params: dict[str, Params], target_names: tuple[str, ...], log_alpha: jax.Array,
                      alpha_opt_state: Any, hparams: Any, config: Any, obs_size: int,
                      action_size: int) -> TrainState:
    """A learner at step 0: copies of `params[name]` as targets for each of `target_names`, and
    fresh Adam states for every network."""
    return TrainState(
        params=params,
        target_params={name: jax.tree.map(jnp.copy, params[name]) for name in target_names},
        opt_state={name: adam_init(p) for name, p in params.items()},
        log_alpha=log_alpha,
        alpha_opt_state=alpha_opt_state,
        step=jnp.zeros((), jnp.int32),
        hparams=hparams,
        config=config,
        obs_size=obs_size,
        action_size=action_size,
    )


def pack_configs(configs: Sequence[Any]) -> Any:
    """The one static Config of a program that trains tasks with these Configs: they must be equal
    (a learner whose tasks may differ defines its own, e.g. OPAC²'s σ head); ValueError otherwise."""
    first = configs[0]
    for other in configs[1:]:
        if other != first:
            differ = [f.name for f in dataclasses.fields(first) if getattr(first, f.name) != getattr(other, f.name)]
            raise ValueError(f"tasks packed into one program must share the learner's settings; they differ in "
                             f"{', '.join(differ)}")
    return first


def to_packed(ts: TrainState, config: Any) -> TrainState:
    """A member's train state, initialised under its own task's Config, in the packed program's
    `config` (from `pack_configs`; equal to its own here)."""
    return ts.replace(config=config)


def reset_keeping_alpha(init_fn: Any, ts: TrainState, key: jax.Array) -> TrainState:
    """A freshly initialised learner (networks, targets, optimizer states) that keeps α, its
    optimizer state and the step counter: the resets of Nikishin et al. 2022."""
    fresh = init_fn(key, ts.obs_size, ts.action_size, ts.config, ts.hparams)
    return fresh.replace(log_alpha=ts.log_alpha, alpha_opt_state=ts.alpha_opt_state, step=ts.step)
