"""Every loss and target, on a tiny batch, against a hand computation of the formula.

Networks are set to constant outputs (zero weights, chosen output bias) wherever that makes the
expected number computable by hand; elsewhere the formula is recomputed with numpy from the same
network outputs.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax.algos import opac2, sac, td3
from tests.algos.helpers import ACT, OBS, TINY, assert_close, constant_net, make_batch

BETA, GAMMA, ALPHA = 0.5, 0.9, 0.3


def reward_and_mask(batch):
    r = np.asarray(batch.incentive) - BETA * np.asarray(batch.cost)
    return r, 1.0 - np.asarray(batch.terminated)  # truncated rows keep bootstrapping


def squashed_logp_np(u, mean, log_std):
    std = np.exp(log_std)
    g = -0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    return (g - np.log(1.0 - np.tanh(u) ** 2)).sum(-1)


def opac2_state(variant="default", entropy="bonus", num_q=None, **kw):
    cfg = opac2.Config(hidden=TINY, variant=variant, entropy=entropy, num_q=num_q, **kw)
    hp = opac2.HParams(beta=BETA, gamma=GAMMA)
    ts = opac2.init(jax.random.PRNGKey(0), OBS, ACT, cfg, hp)
    return ts.replace(log_alpha=jnp.log(jnp.float32(ALPHA)))


def constant_policy(ts, mean, log_std):
    """Set a state-independent policy to N(mean, exp(log_std)) before the tanh, in every state."""
    pi = constant_net(ts.params["pi"], mean)
    pi = dict(pi, log_std=jnp.full((ACT,), log_std, jnp.float32))
    return ts.replace(params=dict(ts.params, pi=pi))


# ------------------------------------------------------------------ OPAC²


def test_opac2_q_target_and_loss_default():
    ts, batch = opac2_state(), make_batch()
    ts = ts.replace(target_params={"v": constant_net(ts.target_params["v"], 2.0)},
                    params=dict(ts.params, q=constant_net(ts.params["q"], 1.5)))
    r, nd = reward_and_mask(batch)
    y = r + GAMMA * nd * 2.0
    y_code = opac2.q_target(ts, batch, jnp.zeros(batch.action.shape))
    assert_close(y_code, y)
    loss, _ = opac2.q_loss(ts.params["q"], ts, batch, y_code)
    assert_close(loss, np.mean((1.5 - y) ** 2))


def test_opac2_td_error_is_target_minus_q():
    ts, batch = opac2_state(), make_batch()
    delta = opac2.td_error(ts, batch, jax.random.PRNGKey(0))
    y = opac2.q_target(ts, batch, jnp.zeros(batch.action.shape))
    q = opac2.q_estimate(ts, batch.obs, batch.action)["q"]
    assert delta.shape == (batch.obs.shape[0],)
    assert_close(delta, y - q)


def test_opac2_no_target_v_bootstraps_from_online_v():
    ts, batch = opac2_state("no_target_v"), make_batch()
    assert ts.target_params == {}
    ts = ts.replace(params=dict(ts.params, v=constant_net(ts.params["v"], -0.7)))
    r, nd = reward_and_mask(batch)
    assert_close(opac2.q_target(ts, batch, jnp.zeros(batch.action.shape)), r + GAMMA * nd * -0.7)


@pytest.mark.parametrize("entropy", ["bonus", "max_entropy"])
def test_opac2_no_v_bootstraps_from_target_q_at_policy_action(entropy):
    ts, batch = opac2_state("no_v", entropy), make_batch()
    assert "v" not in ts.params and set(ts.target_params) == {"q"}
    ts = constant_policy(ts, 0.2, -0.4)
    ts = ts.replace(target_params={"q": constant_net(ts.target_params["q"], 3.0)})
    eps = np.asarray(jax.random.normal(jax.random.PRNGKey(3), batch.action.shape))
    u = 0.2 + np.exp(-0.4) * eps
    logp_next = squashed_logp_np(u, 0.2, -0.4)
    r, nd = reward_and_mask(batch)
    boot = 3.0 - (ALPHA * logp_next if entropy == "max_entropy" else 0.0)
    assert_close(opac2.q_target(ts, batch, jnp.asarray(eps)), r + GAMMA * nd * boot)


@pytest.mark.parametrize("entropy", ["bonus", "max_entropy", "none"])
def test_opac2_v_loss(entropy):
    ts, batch = opac2_state(entropy=entropy), make_batch()
    v_params = constant_net(ts.params["v"], 0.8)
    q_pi = jnp.linspace(-1.0, 1.0, batch.obs.shape[0])
    logp = jnp.linspace(0.5, -2.0, batch.obs.shape[0])
    loss, v = opac2.v_loss(v_params, ts, batch.obs, q_pi, logp)
    target = np.asarray(q_pi) - (ALPHA * np.asarray(logp) if entropy == "max_entropy" else 0.0)
    assert_close(v, np.full(batch.obs.shape[0], 0.8))
    assert_close(loss, np.mean((0.8 - target) ** 2))


def test_opac2_advantage_normalised_over_batch():
    ts = opac2_state()
    q_pi, v = jnp.array([1.0, 2.0, 4.0, -1.0]), jnp.array([0.5, 0.5, 1.0, 0.0])
    adv, raw = opac2.advantage(ts, q_pi, v)
    a = np.asarray(q_pi - v)
    assert_close(raw, a)
    assert_close(adv, (a - a.mean()) / (a.std() + 1e-8))
    ts_raw = opac2_state(normalize_advantage=False)
    assert_close(opac2.advantage(ts_raw, q_pi, v)[0], a)


@pytest.mark.parametrize("entropy", ["bonus", "none"])
def test_opac2_policy_loss_and_score_function_gradient(entropy):
    """Loss value and its gradient w.r.t. the Gaussian's mean and log σ, both by hand."""
    ts, batch = opac2_state(entropy=entropy), make_batch()
    m, l = 0.1, -0.3
    ts = constant_policy(ts, m, l)
    n = batch.obs.shape[0]
    key_pi, key_rp = jax.random.split(jax.random.PRNGKey(7))
    u_pi = np.asarray(m + np.exp(l) * jax.random.normal(key_pi, (n, ACT)))
    eps_rp = np.asarray(jax.random.normal(key_rp, (n, ACT)))
    adv = np.linspace(-1.5, 1.5, n).astype(np.float32)
    alpha = ALPHA if entropy != "none" else 0.0

    loss, _ = opac2.policy_loss(ts.params["pi"], ts, batch.obs, jnp.asarray(u_pi), jnp.asarray(eps_rp),
                                jnp.asarray(adv), ts.params["q"])
    u_rp = m + np.exp(l) * eps_rp
    expected = np.mean(alpha * squashed_logp_np(u_rp, m, l) - adv * squashed_logp_np(u_pi, m, l))
    assert_close(loss, expected, 1e-4)

    grads = jax.grad(lambda p: opac2.policy_loss(p, ts, batch.obs, jnp.asarray(u_pi), jnp.asarray(eps_rp),
                                                 jnp.asarray(adv), ts.params["q"])[0])(ts.params["pi"])
    s2 = np.exp(2 * l)
    # score term: only log N(u_pi; m, σ) differentiates (u_pi and A are constants)
    d_mean = -np.mean(adv[:, None] * (u_pi - m) / s2, axis=0)
    d_logstd = -np.mean(adv[:, None] * ((u_pi - m) ** 2 / s2 - 1.0), axis=0)
    # entropy term through the reparameterised sample: d/du[-log(1 - tanh²u)] = 2 tanh u
    d_mean += alpha * np.mean(2 * np.tanh(u_rp), axis=0)
    d_logstd += alpha * np.mean(-1.0 + 2 * np.tanh(u_rp) * np.exp(l) * eps_rp, axis=0)
    assert_close(grads["MLP_0"]["Dense_2"]["bias"], d_mean, 1e-4)
    assert_close(grads["log_std"], d_logstd, 1e-4)


def test_opac2_no_pg_policy_loss_is_reparameterised():
    ts, batch = opac2_state("no_pg"), make_batch()
    ts = constant_policy(ts, -0.2, 0.1)
    ts = ts.replace(params=dict(ts.params, q=constant_net(ts.params["q"], 2.5)))
    eps = np.asarray(jax.random.normal(jax.random.PRNGKey(1), batch.action.shape))
    loss, _ = opac2.policy_loss(ts.params["pi"], ts, batch.obs, jnp.zeros_like(eps), jnp.asarray(eps), None,
                                ts.params["q"])
    u = -0.2 + np.exp(0.1) * eps
    assert_close(loss, np.mean(ALPHA * squashed_logp_np(u, -0.2, 0.1)) - 2.5, 1e-4)


def test_opac2_original_sac_twin_min_and_soft_v_target():
    ts, batch = opac2_state("original_sac"), make_batch()
    cfg = ts.config
    assert cfg.resolved_num_q == 2 and cfg.resolved_activation == "relu" and cfg.resolved_state_dependent_std
    assert cfg.soft_targets and not cfg.policy_gradient and set(ts.target_params) == {"v"}
    q = constant_net(ts.params["q"], jnp.array([[1.0], [0.4]]))
    assert_close(opac2.q_estimate(ts.replace(params=dict(ts.params, q=q)), batch.obs, batch.action)["q"],
                 np.full(batch.obs.shape[0], 0.4))
    v_params = constant_net(ts.params["v"], 0.0)
    q_pi, logp = jnp.ones(batch.obs.shape[0]), -jnp.ones(batch.obs.shape[0])
    loss, _ = opac2.v_loss(v_params, ts, batch.obs, q_pi, logp)
    assert_close(loss, (0.0 - (1.0 + ALPHA)) ** 2)


def test_opac2_alpha_loss_and_direction():
    logp = jnp.array([-1.0, -3.0])
    h = jnp.float32(-2.0)
    assert_close(opac2.alpha_loss(jnp.log(0.5), logp, h), -np.log(0.5) * (-2.0 + -2.0))
    # entropy (2) above target (-2): the gradient on log α is positive, so descent lowers α
    assert float(jax.grad(opac2.alpha_loss)(jnp.log(0.5), logp, h)) > 0


def test_opac2_entropy_none_turns_alpha_off():
    ts = opac2_state(entropy="none")
    batch = make_batch()
    new, metrics = jax.jit(opac2.update)(ts, batch, jax.random.PRNGKey(0))
    assert "loss/alpha" not in metrics and float(metrics["alpha"]) == 0.0
    assert float(new.log_alpha) == float(ts.log_alpha)


# ------------------------------------------------------------------ SAC


def sac_state(num_q=2):
    cfg = sac.Config(hidden=TINY, num_q=num_q, state_dependent_std=False)
    ts = sac.init(jax.random.PRNGKey(0), OBS, ACT, cfg, sac.HParams(beta=BETA, gamma=GAMMA))
    return ts.replace(log_alpha=jnp.log(jnp.float32(ALPHA)))


@pytest.mark.parametrize("num_q", [1, 2])
def test_sac_clipped_double_q_soft_target(num_q):
    ts, batch = sac_state(num_q), make_batch()
    ts = constant_policy(ts, 0.3, -0.5)
    values = jnp.array([[1.0], [-0.5]])[:num_q]
    ts = ts.replace(target_params={"q": constant_net(ts.target_params["q"], values)})
    eps = np.asarray(jax.random.normal(jax.random.PRNGKey(2), batch.action.shape))
    logp = squashed_logp_np(0.3 + np.exp(-0.5) * eps, 0.3, -0.5)
    r, nd = reward_and_mask(batch)
    boot = float(np.min(values)) - ALPHA * logp
    assert_close(sac.q_target(ts, batch, jnp.asarray(eps)), r + GAMMA * nd * boot, 1e-4)
    q_params = constant_net(ts.params["q"], values)
    y = jnp.zeros(batch.obs.shape[0])
    loss, _ = sac.q_loss(q_params, ts, batch, y)
    assert_close(loss, float(np.sum(np.asarray(values) ** 2)))  # Σ over members of mean squared error


def test_sac_policy_and_alpha_losses():
    ts, batch = sac_state(), make_batch()
    ts = constant_policy(ts, 0.0, -1.0)
    q_params = constant_net(ts.params["q"], jnp.array([[2.0], [1.0]]))
    eps = np.asarray(jax.random.normal(jax.random.PRNGKey(4), batch.action.shape))
    loss, logp = sac.policy_loss(ts.params["pi"], ts, batch.obs, jnp.asarray(eps), q_params)
    expected_logp = squashed_logp_np(np.exp(-1.0) * eps, 0.0, -1.0)
    assert_close(logp, expected_logp, 1e-4)
    assert_close(loss, np.mean(ALPHA * expected_logp - 1.0), 1e-4)
    assert_close(sac.alpha_loss(ts.log_alpha, logp, jnp.float32(-ACT)),
                 -np.log(ALPHA) * (expected_logp.mean() - ACT), 1e-4)


# ------------------------------------------------------------------ TD3


def td3_state(num_q=2):
    cfg = td3.Config(hidden=TINY, num_q=num_q)
    return td3.init(jax.random.PRNGKey(0), OBS, ACT, cfg, td3.HParams(beta=BETA, gamma=GAMMA))


def test_td3_target_smoothing_and_clipped_double_q():
    ts, batch = td3_state(), make_batch()
    eps = 5.0 * np.asarray(jax.random.normal(jax.random.PRNGKey(5), batch.action.shape))  # clip binds often
    mu = np.asarray(td3.actor(ts, ts.target_params["pi"], batch.next_obs))
    a_next = np.clip(mu + np.clip(0.2 * eps, -0.5, 0.5), -1.0, 1.0)
    q_next = np.asarray(td3.q_values(ts, ts.target_params["q"], batch.next_obs, jnp.asarray(a_next)))
    r, nd = reward_and_mask(batch)
    assert_close(td3.q_target(ts, batch, jnp.asarray(eps)), r + GAMMA * nd * q_next.min(0), 1e-5)

    # constant targets: the target is then independent of the action and easy to write down
    ts_c = ts.replace(target_params=dict(ts.target_params, q=constant_net(ts.target_params["q"], jnp.array([[0.2], [0.9]]))))
    assert_close(td3.q_target(ts_c, batch, jnp.asarray(eps)), r + GAMMA * nd * 0.2)


def test_td3_policy_loss_uses_first_critic():
    ts, batch = td3_state(), make_batch()
    q1 = np.asarray(td3.q_values(ts, ts.params["q"], batch.obs, td3.actor(ts, ts.params["pi"], batch.obs)))[0]
    assert_close(td3.policy_loss(ts.params["pi"], ts, batch.obs, ts.params["q"]), -q1.mean())


def test_q_estimate_keys():
    batch = make_batch()
    assert set(td3.q_estimate(td3_state(), batch.obs, batch.action)) == {"q", "q1", "q2"}
    assert set(td3.q_estimate(td3_state(1), batch.obs, batch.action)) == {"q"}
    assert set(opac2.q_estimate(opac2_state(), batch.obs, batch.action)) == {"q"}
