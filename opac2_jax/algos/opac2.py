"""OPAC²: Off-Policy Actor-Critic, SQUAshed and REgularizeD (the paper's Algorithm 1).

One update, in Algorithm 1's order (φ: Q, ψ: V, ψ̄: target V, θ: policy):

1. Q step (line 9): minimise mean[(Q_φ(s,a) − y)²], y = r + γ(1−d)·V_ψ̄(s′), r = i − β·c.
2. V step (lines 10–11): a_π ~ π_θ(·|s) (the pre-update policy); minimise mean[(V_ψ(s) − Q_φ′(s,a_π))²]
   with the Q parameters φ′ *just updated* in step 1.
3. π step (lines 12–15): A = Q_φ′(s,a_π) − V_ψ′(s) with the updated φ′ and ψ′, normalised over the
   batch and held constant; minimise mean[α·log π_θ(a_rp|s) − A·log π_θ(a_π|s)], a_rp reparameterised,
   a_π the step-2 sample held constant so only the score function differentiates.
4. α step (lines 16–17): minimise −log α·(mean log π_θ′(a_π|s) + H_target), with the updated θ′.
   The optimised variable is log α (Appendix B's 5e-4 is "the learning rate of log α"). Writing the
   loss with log α instead of α keeps the paper's gradient sign and makes the step size independent
   of α's current scale. H_target defaults to −|A|, the usual choice for a tanh-squashed Gaussian.
5. Target step (line 18): ψ̄ ← τ·ψ̄ + (1−τ)·ψ′, τ = 0.995.

No clipped double Q: one Q network (num_q > 1 is allowed and then takes the minimum, which the
"original_sac" variant uses).

Variants, as `Config.variant`:
- "default": as above.
- "no_v": no V network; y = r + γ(1−d)·(Q_φ̄(s′,a′)), a′ ~ π_θ(·|s′), with a polyak target Q̄; the
  advantage is Q_φ′(s,a_π) itself, whose batch normalisation subtracts the batch-mean baseline.
- "no_pg": keeps V, but the policy loss is reparameterised: mean[α·log π(a_rp|s) − Q_φ′(s,a_rp)].
- "no_target_v": y bootstraps from the online V_ψ(s′) (no polyak copy).
- "original_sac" (Haarnoja et al. 2018, with Haarnoja et al. 2019's learned α): V with a target,
  soft targets (the V target is Q − α·log π), reparameterised policy loss; defaults to two Q
  networks (minimum taken in the V target and the policy loss), ReLU and a state-dependent σ.

Entropy strategies, as `Config.entropy`:
- "bonus" (default): entropy enters only through the α·log π(a_rp|s) term of the policy loss.
- "max_entropy": additionally SAC's soft value targets: V's target is Q(s,a_π) − α·log π(a_π|s)
  (and, for "no_v", Q's bootstrap is Q̄(s′,a′) − α·log π(a′|s′)). The policy loss keeps its form.
- "none": α is 0 everywhere and is not learned.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional, Sequence

import jax
import jax.numpy as jnp

from opac2_jax import networks as nets
from opac2_jax.allowed_values import check_fields, option
from opac2_jax.algos.common import (
    EntropyHParams,
    TrainState,
    adam_init,
    adam_step,
    as_hparams,
    fresh_train_state,
    init_networks,
    learner_reward,
    nonfinite_flag,
    not_terminal,
    polyak,
    q_estimates,
    reset_keeping_alpha,
    squashed_gaussian_act,
    standard_normal,
    step,
    target_entropy,
)
from opac2_jax.algos.common import pack_configs as common_pack_configs
from opac2_jax.algos.common import to_packed as common_to_packed
from opac2_jax.buffer import Transition

VARIANTS = ("default", "no_v", "no_pg", "no_target_v", "original_sac")
ENTROPY_STRATEGIES = ("bonus", "max_entropy", "none")


@dataclasses.dataclass(frozen=True)
class Config:
    """Static structure of an OPAC² learner; `None` fields take the variant's default."""

    hidden: tuple[int, ...] = option((256, 256), "[1, inf)")  # units per layer
    activation: Optional[str] = None  # tanh (relu for original_sac)
    state_dependent_std: Optional[bool | str] = None  # False (True for original_sac); Appendix B: True on Doggo/Button;
    # networks.PER_MEMBER: both σ forms, each member's `TrainState.switches` choosing (`pack_configs`)
    num_q: Optional[int] = option(None, "[1, inf)")  # 1 (2 for original_sac)
    variant: str = "default"
    entropy: str = "bonus"
    normalize_advantage: bool = True
    adv_eps: float = option(1e-8, "(0, inf)")
    log_std_init: float = option(0.0, "(-inf, inf)")
    batch_size: int = option(256, "[1, inf)")

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown OPAC² variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        if self.entropy not in ENTROPY_STRATEGIES:
            raise ValueError(f"unknown entropy strategy {self.entropy!r}; choose one of {', '.join(ENTROPY_STRATEGIES)}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        check_fields(self)  # each field within its declared domain (ValueError)
        nets.activation_fn(self.resolved_activation)

    @property
    def resolved_activation(self) -> str:
        """The activation actually used."""
        if self.activation is not None:
            return self.activation
        return "relu" if self.variant == "original_sac" else "tanh"

    @property
    def resolved_state_dependent_std(self) -> bool | str:
        """Whether σ is a head of the policy MLP (or PER_MEMBER: chosen per member)."""
        if self.state_dependent_std is not None:
            return self.state_dependent_std
        return self.variant == "original_sac"

    @property
    def resolved_num_q(self) -> int:
        """How many Q networks (their minimum is used wherever Q is read)."""
        if self.num_q is not None:
            return self.num_q
        return 2 if self.variant == "original_sac" else 1

    @property
    def uses_v(self) -> bool:
        """Whether a V network exists and is Q's bootstrap."""
        return self.variant != "no_v"

    @property
    def uses_target(self) -> bool:
        """Whether the bootstrap network (V, or Q for no_v) has a polyak copy."""
        return self.variant != "no_target_v"

    @property
    def policy_gradient(self) -> bool:
        """Score-function policy update (else reparameterised)."""
        return self.variant not in ("no_pg", "original_sac")

    @property
    def soft_targets(self) -> bool:
        """SAC-style soft value targets."""
        return self.variant == "original_sac" or self.entropy == "max_entropy"

    @property
    def learns_alpha(self) -> bool:
        """Whether α is used and learned at all."""
        return self.entropy != "none"


HParams = EntropyHParams  # SAC's too: the same traced scalars (Table 1)


# ---------------------------------------------------------------------- networks


def _policy_net(cfg: Config, action_size: int) -> nets.GaussianPolicy:
    return nets.GaussianPolicy(action_size, cfg.hidden, cfg.resolved_activation,
                               cfg.resolved_state_dependent_std, cfg.log_std_init)


def _q_net(cfg: Config) -> nets.QEnsemble:
    return nets.QEnsemble(cfg.resolved_num_q, cfg.hidden, cfg.resolved_activation)


def _v_net(cfg: Config) -> nets.VNetwork:
    return nets.VNetwork(cfg.hidden, cfg.resolved_activation)


def policy_dist(ts: TrainState, pi_params: Any, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pre-tanh (mean, log σ) of the policy with parameters `pi_params`."""
    net = _policy_net(ts.config, ts.action_size)
    if ts.config.resolved_state_dependent_std == nets.PER_MEMBER:
        return net.apply({"params": pi_params}, obs, ts.switches["std_from_state"])
    return net.apply({"params": pi_params}, obs)


def q_values(ts: TrainState, q_params: Any, obs: jax.Array, action: jax.Array) -> jax.Array:
    """All Q members, shape (num_q, ...)."""
    return _q_net(ts.config).apply({"params": q_params}, obs, action)


def v_value(ts: TrainState, v_params: Any, obs: jax.Array) -> jax.Array:
    """V(s)."""
    return _v_net(ts.config).apply({"params": v_params}, obs)


def _alpha(ts: TrainState) -> jax.Array:
    if not ts.config.learns_alpha:
        return jnp.zeros((), jnp.float32)
    return jnp.exp(ts.log_alpha)


def init(key: jax.Array, obs_size: int, action_size: int, config: Config = Config(),
         hparams: Optional[HParams] = None) -> TrainState:
    """Fresh parameters, targets (copies) and Adam states; α starts at exp(init_log_alpha)."""
    hp = as_hparams(HParams() if hparams is None else hparams)
    modules = {"pi": _policy_net(config, action_size), "q": _q_net(config)}
    if config.uses_v:
        modules["v"] = _v_net(config)
    params = init_networks(key, obs_size, action_size, modules, num_keys=3)
    targets = (("v" if config.uses_v else "q"),) if config.uses_target else ()
    log_alpha = hp.init_log_alpha
    return fresh_train_state(params, targets, log_alpha, adam_init(log_alpha), hp, config,
                             obs_size, action_size)


def reset_networks(ts: TrainState, key: jax.Array) -> TrainState:
    """Re-initialise every network, target and optimizer state, keeping α (Nikishin et al. 2022)."""
    return reset_keeping_alpha(init, ts, key)


def pack_configs(configs: Sequence[Config]) -> Config:
    """The one Config of a program training tasks with these Configs: theirs where they agree, and
    where only the σ form differs (Appendix B: state-dependent on Button and Doggo tasks), a policy
    holding both forms (PER_MEMBER), each member's `TrainState.switches` choosing its own task's.
    ValueError where any other field differs."""
    forms = {c.resolved_state_dependent_std for c in configs}
    if len(forms) == 1:
        return common_pack_configs(configs)
    same = [dataclasses.replace(c, state_dependent_std=nets.PER_MEMBER) for c in configs]
    return common_pack_configs(same)


def to_packed(ts: TrainState, config: Config) -> TrainState:
    """A member initialised under its task's Config, in the packed program's `config`.

    Under PER_MEMBER its policy gains the σ form it does not use and never reads: zero columns for
    the head's log σ outputs (after the mean's), or the free vector at its initial value; its Adam
    moments gain zeros. The member then computes what it computed."""
    if config.resolved_state_dependent_std != nets.PER_MEMBER:
        return common_to_packed(ts, config)
    from_state = ts.config.resolved_state_dependent_std
    if from_state == nets.PER_MEMBER:
        return ts.replace(config=config)
    opt = dict(ts.opt_state)
    adam = opt["pi"]
    grow = lambda tree, fill: _with_both_std_forms(tree, bool(from_state), ts.action_size, fill)  # noqa: E731
    opt["pi"] = adam._replace(mu=grow(adam.mu, 0.0), nu=grow(adam.nu, 0.0))
    params = {**ts.params, "pi": grow(ts.params["pi"], config.log_std_init)}
    flag = jnp.asarray(1.0 if from_state else 0.0, jnp.float32)
    return ts.replace(params=params, opt_state=opt, config=config, switches={"std_from_state": flag})


def _with_both_std_forms(pi: Any, from_state: bool, action_size: int, fill: float) -> Any:
    """Policy parameters (or moments) of one σ form with the other's added: the free vector, at
    `fill`, beside a head; zero log σ columns beside a free vector."""
    pi = dict(pi)
    if from_state:
        pi["log_std"] = jnp.full((action_size,), fill, jnp.float32)
        return pi
    mlp = dict(pi["MLP_0"])
    last = max(mlp, key=lambda name: int(name.split("_")[-1]))  # the output layer, Dense_<len(hidden)>
    mlp[last] = {k: jnp.concatenate([v, jnp.zeros_like(v)], axis=-1) for k, v in mlp[last].items()}
    pi["MLP_0"] = mlp
    return pi


# ---------------------------------------------------------------------- losses


def q_target(ts: TrainState, batch: Transition, eps_next: jax.Array) -> jax.Array:
    """y = r + γ(1−d)·bootstrap(s′), constant for the Q step; `eps_next` is N(0,1) noise for a′ (no_v only)."""
    cfg, hp = ts.config, ts.hparams
    boot_params = ts.target_params if cfg.uses_target else ts.params
    if cfg.uses_v:
        boot = v_value(ts, boot_params["v"], batch.next_obs)
    else:
        mean, log_std = policy_dist(ts, ts.params["pi"], batch.next_obs)
        a_next, _, logp_next = nets.squashed_sample(mean, log_std, eps_next)
        boot = jnp.min(q_values(ts, boot_params["q"], batch.next_obs, a_next), axis=0)
        if cfg.soft_targets:
            boot = boot - _alpha(ts) * logp_next
    y = learner_reward(batch, hp.beta) + hp.gamma * not_terminal(batch) * boot
    return jax.lax.stop_gradient(y)


def q_loss(q_params: Any, ts: TrainState, batch: Transition, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Σ over Q members of mean[(Q(s,a) − y)²]; returns (loss, Q values (num_q, B))."""
    q = q_values(ts, q_params, batch.obs, batch.action)
    return jnp.sum(jnp.mean((q - y[None]) ** 2, axis=-1)), q


def v_loss(v_params: Any, ts: TrainState, obs: jax.Array, q_pi: jax.Array,
           logp_pi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """mean[(V(s) − target)²], target = Q(s,a_π) (− α·log π(a_π|s) with soft targets); returns (loss, V)."""
    target = q_pi
    if ts.config.soft_targets:
        target = target - _alpha(ts) * logp_pi
    v = v_value(ts, v_params, obs)
    return jnp.mean((v - jax.lax.stop_gradient(target)) ** 2), v


def advantage(ts: TrainState, q_pi: jax.Array, v_s: Optional[jax.Array]) -> tuple[jax.Array, jax.Array]:
    """(normalised A, raw A); A = Q(s,a_π) − V(s) (V omitted for no_v), both held constant."""
    raw = q_pi if v_s is None else q_pi - v_s
    raw = jax.lax.stop_gradient(raw)
    if not ts.config.normalize_advantage:
        return raw, raw
    adv = (raw - jnp.mean(raw)) / (jnp.std(raw) + ts.config.adv_eps)
    return adv, raw


def policy_loss(pi_params: Any, ts: TrainState, obs: jax.Array, u_pi: jax.Array, eps_rp: jax.Array,
                adv: Optional[jax.Array], q_params: Any) -> tuple[jax.Array, jax.Array]:
    """mean[α·log π(a_rp|s) − A·log π(a_π|s)] (score function), or mean[α·log π(a_rp|s) − Q(s,a_rp)].

    `u_pi` is the pre-tanh a_π (a constant); `eps_rp` the noise of the reparameterised a_rp; `adv`
    is used by the score-function form, `q_params` by the reparameterised one. Returns (loss, log π(a_rp|s)).
    """
    mean, log_std = policy_dist(ts, pi_params, obs)
    a_rp, _, logp_rp = nets.squashed_sample(mean, log_std, eps_rp)
    bonus = _alpha(ts) * logp_rp
    if ts.config.policy_gradient:
        logp_pi = nets.squashed_log_prob(jax.lax.stop_gradient(u_pi), mean, log_std)
        loss = jnp.mean(bonus - jax.lax.stop_gradient(adv) * logp_pi)
    else:
        q_rp = jnp.min(q_values(ts, q_params, obs, a_rp), axis=0)
        loss = jnp.mean(bonus - q_rp)
    return loss, logp_rp


def alpha_loss(log_alpha: jax.Array, logp: jax.Array, h_target: jax.Array) -> jax.Array:
    """−log α·(mean log π(a_π|s) + H_target): α grows while the entropy is below target."""
    return -log_alpha * (jnp.mean(jax.lax.stop_gradient(logp)) + h_target)


# ---------------------------------------------------------------------- update


def update(ts: TrainState, batch: Transition, key: jax.Array) -> tuple[TrainState, dict[str, jax.Array]]:
    """One gradient step of Q, V, π, α and the target, in Algorithm 1's order (see the module docstring).

    Example, on your own batch::

        import jax, jax.numpy as jnp
        from opac2_jax.algos import opac2
        from opac2_jax.buffer import Transition
        B, O, A = 256, 8, 2
        k = jax.random.PRNGKey(0)
        ts = opac2.init(k, O, A, opac2.Config(), opac2.HParams(beta=0.075))
        batch = Transition(obs=jnp.zeros((B, O)), action=jnp.zeros((B, A)), incentive=jnp.ones(B),
                           cost=jnp.zeros(B), next_obs=jnp.zeros((B, O)), terminated=jnp.zeros(B),
                           truncated=jnp.zeros(B))
        ts, metrics = jax.jit(opac2.update)(ts, batch, jax.random.PRNGKey(1))
    """
    cfg, hp = ts.config, ts.hparams
    obs = batch.obs
    with step("noise"):
        k_next, k_pi, k_rp = jax.random.split(key, 3)
        shape = batch.action.shape
        eps_next, eps_pi, eps_rp = (standard_normal(k, shape) for k in (k_next, k_pi, k_rp))
    params, opt = dict(ts.params), dict(ts.opt_state)
    metrics: dict[str, jax.Array] = {"alpha": _alpha(ts)}

    # 1. Q (line 9).
    with step("Q"):
        y = q_target(ts, batch, eps_next)
        (l_q, q_sa), g_q = jax.value_and_grad(q_loss, has_aux=True)(params["q"], ts, batch, y)
        params["q"], opt["q"] = adam_step(params["q"], g_q, opt["q"], hp.lr)
        metrics["loss/q"] = l_q
        metrics["q_mean"] = jnp.mean(q_sa)

    # 2. V (lines 10–11); a_π comes from the policy before this update's π step.
    with step("V"):
        mean, log_std = policy_dist(ts, params["pi"], obs)
        a_pi, u_pi, logp_pi = nets.squashed_sample(mean, log_std, eps_pi)
        u_pi = jax.lax.stop_gradient(u_pi)
        q_pi = jnp.min(q_values(ts, params["q"], obs, a_pi), axis=0)  # updated φ′
        metrics["entropy"] = -jnp.mean(logp_pi)
        v_new = None
        if cfg.uses_v:
            (l_v, v_s), g_v = jax.value_and_grad(v_loss, has_aux=True)(params["v"], ts, obs, q_pi, logp_pi)
            params["v"], opt["v"] = adam_step(params["v"], g_v, opt["v"], hp.lr)
            v_new = v_value(ts, params["v"], obs)  # updated ψ′
            metrics["loss/v"] = l_v
            metrics["v_mean"] = jnp.mean(v_s)

    # 3. π (lines 12–15).
    with step("pi"):
        adv = None
        if cfg.policy_gradient:
            adv, adv_raw = advantage(ts, q_pi, v_new)
            metrics["adv_mean"] = jnp.mean(adv_raw)
        (l_pi, _), g_pi = jax.value_and_grad(policy_loss, has_aux=True)(
            params["pi"], ts, obs, u_pi, eps_rp, adv, params["q"])
        params["pi"], opt["pi"] = adam_step(params["pi"], g_pi, opt["pi"], hp.lr)
        metrics["loss/pi"] = l_pi

    # 4. α (lines 16–17), on log π of the step-2 actions under the updated policy θ′.
    with step("alpha"):
        log_alpha, alpha_opt = ts.log_alpha, ts.alpha_opt_state
        if cfg.learns_alpha:
            mean2, log_std2 = policy_dist(ts, params["pi"], obs)
            logp_new = nets.squashed_log_prob(u_pi, mean2, log_std2)
            h_target = target_entropy(hp, ts.action_size)
            l_a, g_a = jax.value_and_grad(alpha_loss)(log_alpha, logp_new, h_target)
            log_alpha, alpha_opt = adam_step(log_alpha, g_a, alpha_opt, hp.alpha_lr)
            metrics["loss/alpha"] = l_a

    # 5. Target (line 18).
    with step("target"):
        target = {k: polyak(t, params[k], hp.tau) for k, t in ts.target_params.items()}

    new = ts.replace(params=params, target_params=target, opt_state=opt, log_alpha=log_alpha,
                     alpha_opt_state=alpha_opt, step=ts.step + 1)
    with step("checks"):
        metrics["nonfinite_frac"] = nonfinite_flag(
            [m for k, m in metrics.items()], params, log_alpha)
    return new, metrics


# ---------------------------------------------------------------------- acting and diagnostics


def act(ts: TrainState, obs: jax.Array, key: jax.Array, deterministic: bool) -> jax.Array:
    """A sampled action for exploration, or tanh(mean) when `deterministic` (may be a traced bool)."""
    return squashed_gaussian_act(*policy_dist(ts, ts.params["pi"], obs), key, deterministic)


def q_estimate(ts: TrainState, obs: jax.Array, action: jax.Array) -> dict[str, jax.Array]:
    """{"q": the Q used in targets (min over members)}, plus "q1", "q2", … when num_q > 1."""
    return q_estimates(q_values(ts, ts.params["q"], obs, action))


def td_error(ts: TrainState, batch: Transition, key: jax.Array) -> jax.Array:
    """y − Q(s,a) per sample, with the Q step's own target (current target networks)."""
    eps_next = standard_normal(key, batch.action.shape)
    y = q_target(ts, batch, eps_next)
    return y - jnp.min(q_values(ts, ts.params["q"], batch.obs, batch.action), axis=0)
