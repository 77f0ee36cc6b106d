"""SAC (Haarnoja et al. 2019): twin soft Q with clipped double-Q targets, reparameterised policy, learned α.

One update (φ_i: Q members, φ̄_i: their polyak targets, θ: policy):

1. Q step: a′ ~ π_θ(·|s′); y = r + γ(1−d)·(min_i Q_φ̄i(s′,a′) − α·log π_θ(a′|s′)); minimise
   Σ_i mean[(Q_φi(s,a) − y)²].
2. π step: a_rp reparameterised; minimise mean[α·log π_θ(a_rp|s) − min_i Q_φ′i(s,a_rp)] with the
   Q parameters φ′ just updated in step 1.
3. α step: minimise −log α·(mean log π_θ(a_rp|s) + H_target) on step 2's samples (log π from the
   pre-update θ, as in the reference implementation); H_target = −|A| by default.
4. Targets: φ̄ ← τ·φ̄ + (1−τ)·φ′ every update, τ = 0.995.

`Config.num_q = 1` turns clipped double Q off (Appendix C, Fig. 4). ReLU and a state-dependent σ
throughout, as the paper ran SAC.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import jax
import jax.numpy as jnp

from opac2_jax import networks as nets
from opac2_jax.allowed_values import check_fields, option
from opac2_jax.algos.common import (EntropyHParams, TrainState, adam_init, adam_step, as_hparams, fresh_train_state,
                                    init_networks, learner_reward, nonfinite_flag, not_terminal, polyak, q_estimates,
                                    reset_keeping_alpha, squashed_gaussian_act, standard_normal, step,
                                    target_entropy)
from opac2_jax.buffer import Transition


@dataclasses.dataclass(frozen=True)
class Config:
    """Static structure of a SAC learner."""

    hidden: tuple[int, ...] = option((256, 256), "[1, inf)")  # units per layer
    activation: str = "relu"
    state_dependent_std: bool = True
    num_q: int = option(2, "[1, inf)")
    log_std_init: float = option(0.0, "(-inf, inf)")
    batch_size: int = option(256, "[1, inf)")

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        check_fields(self)  # each field within its declared domain (ValueError)
        nets.activation_fn(self.activation)


HParams = EntropyHParams  # OPAC²'s: the same traced scalars (Table 1)


def _policy_net(cfg: Config, action_size: int) -> nets.GaussianPolicy:
    return nets.GaussianPolicy(action_size, cfg.hidden, cfg.activation, cfg.state_dependent_std, cfg.log_std_init)


def _q_net(cfg: Config) -> nets.QEnsemble:
    return nets.QEnsemble(cfg.num_q, cfg.hidden, cfg.activation)


def policy_dist(ts: TrainState, pi_params: Any, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pre-tanh (mean, log σ) of the policy with parameters `pi_params`."""
    return _policy_net(ts.config, ts.action_size).apply({"params": pi_params}, obs)


def q_values(ts: TrainState, q_params: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
    """All Q members, shape (num_q, ...)."""
    return _q_net(ts.config).apply({"params": q_params}, obs, action)


def init(key: jax.Array, obs_size: int, action_size: int, config: Config = Config(),
         hparams: Optional[HParams] = None) -> TrainState:
    """Fresh policy and Q ensemble, target copies of Q, Adam states; α starts at exp(init_log_alpha)."""
    hp = as_hparams(HParams() if hparams is None else hparams)
    params = init_networks(key, obs_size, action_size,
                           {"pi": _policy_net(config, action_size), "q": _q_net(config)})
    log_alpha = hp.init_log_alpha
    return fresh_train_state(params, ("q",), log_alpha, adam_init(log_alpha), hp, config,
                             obs_size, action_size)


def reset_networks(ts: TrainState, key: jax.Array) -> TrainState:
    """Re-initialise every network, target and optimizer state, keeping α (Nikishin et al. 2022)."""
    return reset_keeping_alpha(init, ts, key)


def q_target(ts: TrainState, batch: Transition, eps_next: jax.Array) -> jax.Array:
    """y = r + γ(1−d)·(min_i Q̄_i(s′,a′) − α·log π(a′|s′)), a′ from N(0,1) noise `eps_next`; constant."""
    hp = ts.hparams
    mean, log_std = policy_dist(ts, ts.params["pi"], batch.next_obs)
    a_next, _, logp_next = nets.squashed_sample(mean, log_std, eps_next)
    q_next = jnp.min(q_values(ts, ts.target_params["q"], batch.next_obs, a_next), axis=0)
    soft = q_next - jnp.exp(ts.log_alpha) * logp_next
    y = learner_reward(batch, hp.beta) + hp.gamma * not_terminal(batch) * soft
    return jax.lax.stop_gradient(y)


def q_loss(q_params: Any, ts: TrainState, batch: Transition, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Σ over Q members of mean[(Q(s,a) − y)²]; returns (loss, Q values (num_q, B))."""
    q = q_values(ts, q_params, batch.obs, batch.action)
    return jnp.sum(jnp.mean((q - y[None]) ** 2, axis=-1)), q


def policy_loss(pi_params: Any, ts: TrainState, obs: jax.Array, eps_rp: jax.Array,
                q_params: Any) -> tuple[jax.Array, jax.Array]:
    """mean[α·log π(a_rp|s) − min_i Q_i(s,a_rp)]; returns (loss, log π(a_rp|s))."""
    mean, log_std = policy_dist(ts, pi_params, obs)
    a_rp, _, logp_rp = nets.squashed_sample(mean, log_std, eps_rp)
    q_rp = jnp.min(q_values(ts, q_params, obs, a_rp), axis=0)
    return jnp.mean(jnp.exp(ts.log_alpha) * logp_rp - q_rp), logp_rp


def alpha_loss(log_alpha: jax.Array, logp: jax.Array, h_target: jax.Array) -> jax.Array:
    """−log α·(mean log π + H_target): α grows while the entropy is below target."""
    return -log_alpha * (jnp.mean(jax.lax.stop_gradient(logp)) + h_target)


def update(ts: TrainState, batch: Transition, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
    """One gradient step of Q, π, α and the targets (see the module docstring for the order).

    Example, on your own batch::

        import jax, jax.numpy as jnp
        from opac2_jax.algos import sac
        from opac2_jax.buffer import Transition
        B, O, A = 256, 8, 2
        ts = sac.init(jax.random.PRNGKey(0), O, A, sac.Config(num_q=2), sac.HParams(beta=0.075))
        batch = Transition(obs=jnp.zeros((B, O)), action=jnp.zeros((B, A)), incentive=jnp.ones(B),
                           cost=jnp.zeros(B), next_obs=jnp.zeros((B, O)), terminated=jnp.zeros(B),
                           truncated=jnp.zeros(B))
        ts, metrics = jax.jit(sac.update)(ts, batch, jax.random.PRNGKey(1))
    """
    hp = ts.hparams
    with step("noise"):
        k_next, k_rp = jax.random.split(key)
        eps_next = standard_normal(k_next, batch.action.shape)
        eps_rp = standard_normal(k_rp, batch.action.shape)
    params, opt = dict(ts.params), dict(ts.opt_state)

    with step("Q"):  # 1.
        y = q_target(ts, batch, eps_next)
        (l_q, q_sa), g_q = jax.value_and_grad(q_loss, has_aux=True)(params["q"], ts, batch, y)
        params["q"], opt["q"] = adam_step(params["q"], g_q, opt["q"], hp.lr)

    with step("pi"):  # 2.
        (l_pi, logp_rp), g_pi = jax.value_and_grad(policy_loss, has_aux=True)(
            params["pi"], ts, batch.obs, eps_rp, params["q"])
        params["pi"], opt["pi"] = adam_step(params["pi"], g_pi, opt["pi"], hp.lr)

    with step("alpha"):  # 3.
        h_target = target_entropy(hp, ts.action_size)
        l_a, g_a = jax.value_and_grad(alpha_loss)(ts.log_alpha, logp_rp, h_target)
        log_alpha, alpha_opt = adam_step(ts.log_alpha, g_a, ts.alpha_opt_state, hp.alpha_lr)

    with step("target"):  # 4.
        target = {"q": polyak(ts.target_params["q"], params["q"], hp.tau)}
    metrics = {
        "loss/q": l_q,
        "loss/pi": l_pi,
        "loss/alpha": l_a,
        "alpha": jnp.exp(ts.log_alpha),
        "q_mean": jnp.mean(q_sa),
        "entropy": -jnp.mean(logp_rp),
    }
    with step("checks"):
        metrics["nonfinite_frac"] = nonfinite_flag(list(metrics.values()), params, log_alpha)
    new = ts.replace(params=params, target_params=target, opt_state=opt, log_alpha=log_alpha,
                     alpha_opt_state=alpha_opt, step=ts.step + 1)
    return new, metrics


def act(ts: TrainState, obs: jax.Array, key: jax.Array, deterministic: bool) -> jax.Array:
    """A sampled action for exploration, or tanh(mean) when `deterministic` (may be a traced bool)."""
    mean, log_std = policy_dist(ts, ts.params["pi"], obs)
    return squashed_gaussian_act(mean, log_std, key, deterministic)


def q_estimate(ts: TrainState, obs: jax.Array, action: jax.Array) -> dict[str, jax.Array]:
    """{"q": min over members (the bootstrapped value)}, plus "q1", "q2", … when num_q > 1."""
    return q_estimates(q_values(ts, ts.params["q"], obs, action))


def td_error(ts: TrainState, batch: Transition, key: jax.Array) -> jax.Array:
    """y − min_i Q_i(s,a) per sample, with the Q step's own soft target."""
    y = q_target(ts, batch, standard_normal(key, batch.action.shape))
    return y - jnp.min(q_values(ts, ts.params["q"], batch.obs, batch.action), axis=0)
