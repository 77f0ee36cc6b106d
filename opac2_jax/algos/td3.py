"""TD3 (Fujimoto et al. 2018): twin Q, target-policy smoothing, delayed actor and target updates.

One update (φ_i: Q members, θ: deterministic actor μ, bars: polyak targets):

1. Q step: a′ = clip(μ_θ̄(s′) + clip(σ·ε, −c, c), −1, 1); y = r + γ(1−d)·min_i Q_φ̄i(s′,a′);
   minimise Σ_i mean[(Q_φi(s,a) − y)²].
2. Every `policy_delay`-th update (those with step % policy_delay == 0, the first one included):
   minimise −mean Q_φ′1(s, μ_θ(s)) with the Q parameters φ′ just updated, then move both targets,
   θ̄ ← τ·θ̄ + (1−τ)·θ and φ̄ ← τ·φ̄ + (1−τ)·φ′. The skip is a `lax.cond` on the traced step counter,
   so one compiled update serves both cases; under a vmap whose members share the counter the
   predicate stays unbatched and the skipped branch is not computed.

Exploration adds N(0, expl_noise²) to μ(s) in `act`. `Config.num_q = 1` turns clipped double Q off.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import jax
import jax.numpy as jnp
from flax import struct

from opac2_jax import networks as nets
from opac2_jax.allowed_values import check_fields, option
from opac2_jax.hyperparameters import field as hparam
from opac2_jax.algos.common import (TrainState, adam_step, as_hparams, fresh_train_state, init_networks,
                                    learner_reward, nonfinite_flag, not_terminal, polyak, reset_keeping_alpha,
                                    standard_normal, step)
from opac2_jax.buffer import Transition


@dataclasses.dataclass(frozen=True)
class Config:
    """Static structure of a TD3 learner."""

    hidden: tuple[int, ...] = option((256, 256), "[1, inf)")  # units per layer
    activation: str = "relu"
    num_q: int = option(2, "[1, inf)")
    policy_delay: int = option(2, "[1, inf)")
    batch_size: int = option(256, "[1, inf)")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        check_fields(self)  # each field within its declared domain (ValueError)
        nets.activation_fn(self.activation)


@struct.dataclass
class HParams:
    """Traced scalar hyperparameters (vmappable like seeds); defaults, domains and help in
    `opac2_jax.hyperparameters` (Table 1 and Fujimoto et al.)."""

    lr: float = hparam("lr")
    beta: float = hparam("beta")
    gamma: float = hparam("gamma")
    tau: float = hparam("tau")
    policy_noise: float = hparam("policy_noise")
    noise_clip: float = hparam("noise_clip")
    expl_noise: float = hparam("expl_noise")


def _actor_net(cfg: Config, action_size: int) -> nets.DeterministicActor:
    return nets.DeterministicActor(action_size, cfg.hidden, cfg.activation)


def _q_net(cfg: Config) -> nets.QEnsemble:
    return nets.QEnsemble(cfg.num_q, cfg.hidden, cfg.activation)


def actor(ts: TrainState, pi_params: Any, obs: jax.Array) -> jax.Array:
    """μ(s) in [-1, 1]^A."""
    return _actor_net(ts.config, ts.action_size).apply({"params": pi_params}, obs)


def q_values(ts: TrainState, q_params: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
    """All Q members, shape (num_q, ...)."""
    return _q_net(ts.config).apply({"params": q_params}, obs, action)


def init(key: jax.Array, obs_size: int, action_size: int, config: Config = Config(),
         hparams: Optional[HParams] = None) -> TrainState:
    """Fresh actor and Q ensemble with target copies and Adam states (log_alpha is an unused 0)."""
    hp = as_hparams(HParams() if hparams is None else hparams)
    params = init_networks(key, obs_size, action_size,
                           {"pi": _actor_net(config, action_size), "q": _q_net(config)})
    return fresh_train_state(params, ("pi", "q"), jnp.zeros((), jnp.float32), (), hp, config,
                             obs_size, action_size)


def reset_networks(ts: TrainState, key: jax.Array) -> TrainState:
    """Re-initialise every network, target and optimizer state; the step counter is kept."""
    return reset_keeping_alpha(init, ts, key)


def q_target(ts: TrainState, batch: Transition, eps_next: jax.Array) -> jax.Array:
    """y = r + γ(1−d)·min_i Q̄_i(s′, a′) with the smoothed target action; `eps_next` is N(0,1); constant."""
    hp = ts.hparams
    noise = jnp.clip(hp.policy_noise * eps_next, -hp.noise_clip, hp.noise_clip)
    a_next = jnp.clip(actor(ts, ts.target_params["pi"], batch.next_obs) + noise, -1.0, 1.0)
    q_next = jnp.min(q_values(ts, ts.target_params["q"], batch.next_obs, a_next), axis=0)
    y = learner_reward(batch, hp.beta) + hp.gamma * not_terminal(batch) * q_next
    return jax.lax.stop_gradient(y)


def q_loss(q_params: Any, ts: TrainState, batch: Transition, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Σ over Q members of mean[(Q(s,a) − y)²]; returns (loss, Q values (num_q, B))."""
    q = q_values(ts, q_params, batch.obs, batch.action)
    return jnp.sum(jnp.mean((q - y[None]) ** 2, axis=-1)), q


def policy_loss(pi_params: Any, ts: TrainState, obs: jax.Array, q_params: Any) -> jax.Array:
    """−mean Q_1(s, μ(s)): the deterministic policy gradient through the first critic."""
    return -jnp.mean(q_values(ts, q_params, obs, actor(ts, pi_params, obs))[0])


def update(ts: TrainState, batch: Transition, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
    """One critic step and, every `policy_delay` steps, one actor step plus both target moves.

    Example, on your own batch::

        import jax, jax.numpy as jnp
        from opac2_jax.algos import td3
        from opac2_jax.buffer import Transition
        B, O, A = 256, 8, 2
        ts = td3.init(jax.random.PRNGKey(0), O, A, td3.Config(), td3.HParams(beta=0.075))
        batch = Transition(obs=jnp.zeros((B, O)), action=jnp.zeros((B, A)), incentive=jnp.ones(B),
                           cost=jnp.zeros(B), next_obs=jnp.zeros((B, O)), terminated=jnp.zeros(B),
                           truncated=jnp.zeros(B))
        ts, metrics = jax.jit(td3.update)(ts, batch, jax.random.PRNGKey(1))
    """
    hp, cfg = ts.hparams, ts.config
    params, opt = dict(ts.params), dict(ts.opt_state)

    with step("noise"):
        eps = standard_normal(key, batch.action.shape)
    with step("Q"):  # 1.
        y = q_target(ts, batch, eps)
        (l_q, q_sa), g_q = jax.value_and_grad(q_loss, has_aux=True)(params["q"], ts, batch, y)
        params["q"], opt["q"] = adam_step(params["q"], g_q, opt["q"], hp.lr)

    do_actor = ts.step % cfg.policy_delay == 0

    def actor_step(_):
        with step("pi"):  # 2.
            l_pi, g_pi = jax.value_and_grad(policy_loss)(params["pi"], ts, batch.obs, params["q"])
            pi, opt_pi = adam_step(params["pi"], g_pi, opt["pi"], hp.lr)
        with step("target"):  # 3.
            target = {"pi": polyak(ts.target_params["pi"], pi, hp.tau),
                      "q": polyak(ts.target_params["q"], params["q"], hp.tau)}
        return pi, opt_pi, target, l_pi

    def skip(_):
        with step("pi"):  # the loss is still reported
            l_pi = policy_loss(params["pi"], ts, batch.obs, params["q"])
        return params["pi"], opt["pi"], ts.target_params, l_pi

    params["pi"], opt["pi"], target, l_pi = jax.lax.cond(do_actor, actor_step, skip, None)
    metrics = {
        "loss/q": l_q,
        "loss/pi": l_pi,
        "q_mean": jnp.mean(q_sa),
        "actor_updated": do_actor.astype(jnp.float32),
    }
    with step("checks"):
        metrics["nonfinite_frac"] = nonfinite_flag([l_q, l_pi], params)
    new = ts.replace(params=params, target_params=target, opt_state=opt, step=ts.step + 1)
    return new, metrics


def act(ts: TrainState, obs: jax.Array, key: jax.Array, deterministic: bool) -> jax.Array:
    """μ(s), plus clipped Gaussian exploration noise (σ = expl_noise) unless `deterministic`."""
    mu = actor(ts, ts.params["pi"], obs)
    if isinstance(deterministic, bool) and deterministic:
        return mu
    noisy = jnp.clip(mu + ts.hparams.expl_noise * standard_normal(key, mu.shape), -1.0, 1.0)
    if isinstance(deterministic, bool):
        return noisy
    return jnp.where(deterministic, mu, noisy)


def q_estimate(ts: TrainState, obs: jax.Array, action: jax.Array) -> dict[str, jax.Array]:
    """{"q": min over members (the bootstrapped value)}, plus "q1", "q2", … when num_q > 1."""
    q = q_values(ts, ts.params["q"], obs, action)
    out = {"q": jnp.min(q, axis=0)}
    if q.shape[0] > 1:
        out.update({f"q{i + 1}": q[i] for i in range(q.shape[0])})
    return out


def td_error(ts: TrainState, batch: Transition, key: jax.Array) -> jax.Array:
    """y − min_i Q_i(s,a) per sample, with the Q step's own smoothed target."""
    y = q_target(ts, batch, standard_normal(key, batch.action.shape))
    return y - jnp.min(q_values(ts, ts.params["q"], batch.obs, batch.action), axis=0)
