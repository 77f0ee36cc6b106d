"""Networks: squashed-Gaussian log-probabilities, std options, ensembles."""

import jax
import jax.numpy as jnp
import numpy as np

from opac2_jax import networks as nets


def test_squashed_log_prob_matches_change_of_variables():
    u = jnp.array([[-1.2, 0.3], [0.0, 2.0]])
    mean, log_std = jnp.array([[0.1, -0.2], [0.5, 1.0]]), jnp.array([[-0.5, 0.2], [0.0, -1.0]])
    std = np.exp(np.asarray(log_std))
    gauss = -0.5 * ((np.asarray(u) - np.asarray(mean)) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    expected = (gauss - np.log(1 - np.tanh(np.asarray(u)) ** 2)).sum(-1)
    np.testing.assert_allclose(nets.squashed_log_prob(u, mean, log_std), expected, rtol=1e-5)


def test_tanh_correction_finite_where_naive_form_fails():
    u = jnp.array([[30.0, -40.0]])
    assert np.isfinite(float(nets.tanh_log_det_jacobian(u)[0]))
    # log(1 - tanh(u)^2) ~ log 4 - 2|u| for large |u|
    np.testing.assert_allclose(nets.tanh_log_det_jacobian(u)[0], 2 * np.log(4.0) - 140.0, rtol=1e-5)
    with np.errstate(divide="ignore"):
        assert np.isinf(np.log(1 - np.tanh(np.float32(30.0)) ** 2))  # the naive form underflows


def test_squashed_sample_reparameterised():
    mean, log_std, eps = jnp.zeros((1, 2)), jnp.zeros((1, 2)), jnp.array([[0.5, -1.0]])
    a, u, logp = nets.squashed_sample(mean, log_std, eps)
    np.testing.assert_allclose(u, eps)
    np.testing.assert_allclose(a, np.tanh(eps))
    g = jax.grad(lambda m: nets.squashed_sample(m, log_std, eps)[0].sum())(mean)
    np.testing.assert_allclose(g, 1 - np.tanh(eps) ** 2, rtol=1e-6)


def test_policy_std_options_and_bounds():
    obs = jnp.ones((4, 3))
    indep = nets.GaussianPolicy(2, (8,), "tanh", False, -0.5)
    p = indep.init(jax.random.PRNGKey(0), obs)
    assert "log_std" in p["params"]
    mean, log_std = indep.apply(p, obs)
    assert mean.shape == (4, 2) and np.allclose(log_std, -0.5)
    dep = nets.GaussianPolicy(2, (8,), "relu", True)
    p = dep.init(jax.random.PRNGKey(0), obs)
    assert "log_std" not in p["params"]
    _, log_std = dep.apply(p, obs * 1e4)
    assert float(log_std.max()) <= nets.LOG_STD_MAX and float(log_std.min()) >= nets.LOG_STD_MIN


def test_q_ensemble_members_are_independent():
    q = nets.QEnsemble(3, (8,), "relu")
    obs, act = jnp.ones((5, 3)), jnp.ones((5, 2))
    p = q.init(jax.random.PRNGKey(0), obs, act)
    out = q.apply(p, obs, act)
    assert out.shape == (3, 5)
    assert len(np.unique(np.round(np.asarray(out[:, 0]), 6))) == 3
    actor = nets.DeterministicActor(2, (8,))
    a = actor.apply(actor.init(jax.random.PRNGKey(0), obs), obs * 100)
    assert float(jnp.abs(a).max()) <= 1.0
