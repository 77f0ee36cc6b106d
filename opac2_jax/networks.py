"""Flax (linen) networks shared by OPAC², SAC and TD3, and the squashed-Gaussian arithmetic.

Every network is a 2×256 MLP by default (paper Table 1). The squashed Gaussian is handled in its
pre-tanh coordinate `u` (a = tanh(u)): log-probabilities of stored actions are computed from `u`,
never from `atanh(a)`, which loses all precision as |a| → 1.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": nn.tanh,
    "relu": nn.relu,
    "elu": nn.elu,
    "gelu": nn.gelu,
    "swish": nn.swish,
}

# `GaussianPolicy(state_dependent_std=PER_MEMBER)`: both σ forms, chosen per member by a traced flag.
PER_MEMBER = "per_member"

# Bounds of log σ (Haarnoja et al.'s reference values): σ ∈ [2e-9, 7.4].
LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def activation_fn(name: str) -> Callable[[jax.Array], jax.Array]:
    """Look an activation up by name so configs stay plain, hashable strings."""
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"unknown activation {name!r}; choose one of {', '.join(ACTIVATIONS)}") from None


class MLP(nn.Module):
    """Hidden layers with one activation and a linear output layer."""

    hidden: Sequence[int]
    out: int
    activation: str = "relu"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = activation_fn(self.activation)
        for width in self.hidden:
            x = act(nn.Dense(width)(x))
        return nn.Dense(self.out)(x)


class GaussianPolicy(nn.Module):
    """Mean and log σ of the pre-tanh Gaussian; σ depends on the state only when asked to.

    A state-independent σ is a free parameter vector (the OPAC² choice for Point/Car Goal and Push);
    a state-dependent one is a second head of the same MLP (SAC, Doggo and Button tasks).
    `state_dependent_std=PER_MEMBER` holds both (the head and the vector; the one not chosen is
    never read, so it gets zero gradients) and `std_from_state`, a traced flag, chooses per call:
    one program then trains members of both kinds (tasks packed into one program).
    """

    action_size: int
    hidden: Sequence[int] = (256, 256)
    activation: str = "tanh"
    state_dependent_std: bool | str = False
    log_std_init: float = 0.0

    @nn.compact
    def __call__(self, obs: jax.Array, std_from_state: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
        if self.state_dependent_std == PER_MEMBER:
            out = MLP(self.hidden, 2 * self.action_size, self.activation)(obs)
            mean, head = jnp.split(out, 2, axis=-1)
            free = self.param("log_std", nn.initializers.constant(self.log_std_init), (self.action_size,))
            log_std = jnp.where(std_from_state > 0, head + self.log_std_init, jnp.broadcast_to(free, mean.shape))
        elif self.state_dependent_std:
            out = MLP(self.hidden, 2 * self.action_size, self.activation)(obs)
            mean, log_std = jnp.split(out, 2, axis=-1)
            log_std = log_std + self.log_std_init
        else:
            mean = MLP(self.hidden, self.action_size, self.activation)(obs)
            free = self.param("log_std", nn.initializers.constant(self.log_std_init), (self.action_size,))
            log_std = jnp.broadcast_to(free, mean.shape)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class DeterministicActor(nn.Module):
    """TD3's actor: a tanh-bounded action in [-1, 1]^A."""

    action_size: int
    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jnp.tanh(MLP(self.hidden, self.action_size, self.activation)(obs))


class QNetwork(nn.Module):
    """Q(s, a) from the concatenated observation and action."""

    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        return MLP(self.hidden, 1, self.activation)(x)[..., 0]


class QEnsemble(nn.Module):
    """`num_q` independent Q networks evaluated at once; output has a leading (num_q,) axis.

    The members share nothing but the input; `nn.vmap` gives each its own parameters (stacked on
    axis 0) and its own initialisation key, so twins start apart as clipped double Q requires.
    """

    num_q: int = 2
    hidden: Sequence[int] = (256, 256)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        ensemble = nn.vmap(
            QNetwork,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.num_q,
        )
        return ensemble(self.hidden, self.activation)(obs, action)


class VNetwork(nn.Module):
    """The state value V(s)."""

    hidden: Sequence[int] = (256, 256)
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1, self.activation)(obs)[..., 0]


# ---------------------------------------------------------------------- padded observations

# Where every network of this module reads its input: the first Dense layer of its first MLP, whose
# kernel's second-to-last axis runs over the input, the observation first (then the action, for Q).
FIRST_LAYER = ("MLP_0", "Dense_0", "kernel")


def _is_first_layer(path: tuple) -> bool:
    keys = tuple(getattr(k, "key", getattr(k, "name", None)) for k in path)
    return keys[-len(FIRST_LAYER):] == FIRST_LAYER


def widen_inputs(tree: Any, obs_size: int, width: int) -> Any:
    """`tree` (parameters, or anything shaped like them: Adam moments, a whole train state) for
    observations zero-padded from `obs_size` to `width`: zero rows inserted into every first-layer
    kernel after its observation rows (before a critic's action rows).

    Zero rows times zero inputs add nothing, so the network computes what it did; their gradients
    are zero too, so Adam and polyak averaging keep them zero."""
    if width == obs_size:
        return tree
    if width < obs_size:
        raise ValueError(f"cannot widen inputs of {obs_size} observations to {width}")

    def widen(path: tuple, x: Any) -> Any:
        if not _is_first_layer(path):
            return x
        pad = [(0, 0)] * x.ndim
        pad[-2] = (0, width - obs_size)
        head, tail = x[..., :obs_size, :], x[..., obs_size:, :]
        return jnp.concatenate([jnp.pad(head, pad), tail], axis=-2)

    return jax.tree_util.tree_map_with_path(widen, tree)


def pad_observations(obs: jax.Array, width: int) -> jax.Array:
    """`obs` with zeros appended along its last axis up to `width`."""
    extra = width - obs.shape[-1]
    if extra == 0:
        return obs
    return jnp.pad(obs, [(0, 0)] * (obs.ndim - 1) + [(0, extra)])


# ---------------------------------------------------------------------- squashed Gaussian arithmetic


def gaussian_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """Diagonal-Gaussian log density of pre-tanh `u`, summed over the last axis."""
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z * z - log_std - _HALF_LOG_2PI, axis=-1)


def tanh_log_det_jacobian(u: jax.Array) -> jax.Array:
    """Σ log(1 − tanh(u)²), written as 2·(log 2 − u − softplus(−2u)) so it stays finite for large |u|."""
    return jnp.sum(2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)


def squashed_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log π(tanh(u) | s) for a policy with pre-tanh Gaussian (mean, log_std)."""
    return gaussian_log_prob(u, mean, log_std) - tanh_log_det_jacobian(u)


def squashed_sample(mean: jax.Array, log_std: jax.Array, eps: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Reparameterised sample from standard-normal `eps`: returns (action, pre-tanh u, log π(action|s)).

    Gradients flow through both the action and its log-probability (the reparameterisation trick).
    """
    u = mean + jnp.exp(log_std) * eps
    return jnp.tanh(u), u, squashed_log_prob(u, mean, log_std)
