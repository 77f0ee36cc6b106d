"""Updates: they lower their losses on a fixed batch, keep their structure, and respect the schedule."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax.algos import common, opac2, sac, td3
from tests.algos.helpers import ACT, OBS, TINY, make_batch

OPAC2_CASES = [("default", "bonus"), ("no_v", "bonus"), ("no_pg", "bonus"), ("no_target_v", "bonus"),
               ("original_sac", "bonus"), ("default", "max_entropy"), ("default", "none")]


def run_updates(algo, ts, batch, n=60):
    def body(ts, k):
        return algo.update(ts, batch, k)
    return jax.jit(lambda ts: jax.lax.scan(body, ts, jax.random.split(jax.random.PRNGKey(1), n)))(ts)


def cases():
    out = [(opac2, opac2.Config(hidden=TINY, variant=v, entropy=e), opac2.HParams(lr=3e-3, beta=0.1))
           for v, e in OPAC2_CASES]
    out += [(sac, sac.Config(hidden=TINY, num_q=q), sac.HParams(lr=3e-3, beta=0.1)) for q in (1, 2)]
    out += [(td3, td3.Config(hidden=TINY, num_q=q), td3.HParams(lr=3e-3, beta=0.1)) for q in (1, 2)]
    return out


def case_id(c):
    algo, cfg, _ = c
    name = algo.__name__.rsplit(".", 1)[-1]
    if algo is opac2:
        return f"{name}-{cfg.variant}-{cfg.entropy}"
    return f"{name}-q{cfg.num_q}"


@pytest.mark.parametrize("case", cases(), ids=case_id)
def test_update_lowers_q_loss_on_fixed_batch(case):
    """Full updates on one batch drive the Q loss down (V's moving target is tested apart, below)."""
    algo, cfg, hp = case
    ts = algo.init(jax.random.PRNGKey(0), OBS, ACT, cfg, hp)
    batch = make_batch(batch=32)
    new, metrics = run_updates(algo, ts, batch)
    assert int(new.step) == 60
    assert float(jnp.max(metrics["nonfinite_frac"])) == 0.0
    first, last = float(metrics["loss/q"][0]), float(metrics["loss/q"][-5:].mean())
    assert last < 0.8 * first, (first, last)
    # the tree structure is unchanged, so the update can sit in a scan
    assert jax.tree.structure(new) == jax.tree.structure(ts)
    expected = {"loss/q", "loss/pi", "q_mean", "nonfinite_frac"}
    assert expected <= set(metrics)
    if algo is opac2:
        assert ("loss/v" in metrics) == cfg.uses_v and ("adv_mean" in metrics) == cfg.policy_gradient
        assert ("loss/alpha" in metrics) == cfg.learns_alpha and "entropy" in metrics


@pytest.mark.parametrize("algo", [opac2, sac, td3], ids=["opac2", "sac", "td3"])
def test_policy_gradient_steps_lower_policy_loss(algo):
    """A few Adam steps on the policy loss alone (critics, noise and advantages frozen) lower it."""
    ts = algo.init(jax.random.PRNGKey(0), OBS, ACT, algo.Config(hidden=TINY))
    batch = make_batch(batch=32)
    eps = jax.random.normal(jax.random.PRNGKey(2), batch.action.shape)
    if algo is opac2:
        adv = jnp.linspace(-1, 1, 32)
        u_pi = jax.random.normal(jax.random.PRNGKey(3), batch.action.shape)
        loss = lambda p: opac2.policy_loss(p, ts, batch.obs, u_pi, eps, adv, ts.params["q"])[0]
    elif algo is sac:
        loss = lambda p: sac.policy_loss(p, ts, batch.obs, eps, ts.params["q"])[0]
    else:
        loss = lambda p: td3.policy_loss(p, ts, batch.obs, ts.params["q"])

    @jax.jit
    def descend(p):
        def body(carry, _):
            p, o = carry
            p, o = common.adam_step(p, jax.grad(loss)(p), o, jnp.float32(1e-2))
            return (p, o), None
        return jax.lax.scan(body, (p, common.adam_init(p)), None, length=20)[0][0]

    p0 = ts.params["pi"]
    assert float(loss(descend(p0))) < float(loss(p0))


@pytest.mark.parametrize("entropy", ["bonus", "max_entropy"])
def test_v_steps_lower_v_loss(entropy):
    """Adam steps on the V loss with its target frozen (as within one update) lower it."""
    ts = opac2.init(jax.random.PRNGKey(0), OBS, ACT, opac2.Config(hidden=TINY, entropy=entropy))
    batch = make_batch(batch=32)
    q_pi, logp = jnp.linspace(-2, 2, 32), jnp.linspace(1, -1, 32)
    loss = lambda p: opac2.v_loss(p, ts, batch.obs, q_pi, logp)[0]

    @jax.jit
    def descend(p):
        def body(carry, _):
            p, o = carry
            return common.adam_step(p, jax.grad(loss)(p), o, jnp.float32(1e-2)), None
        return jax.lax.scan(body, (p, common.adam_init(p)), None, length=30)[0][0]

    p0 = ts.params["v"]
    assert float(loss(descend(p0))) < 0.8 * float(loss(p0))


def test_alpha_moves_toward_target_entropy():
    ts = opac2.init(jax.random.PRNGKey(0), OBS, ACT, opac2.Config(hidden=TINY), opac2.HParams(target_entropy=-10.0))
    new, m = jax.jit(opac2.update)(ts, make_batch(), jax.random.PRNGKey(0))
    assert float(m["entropy"]) > -10.0 and float(new.log_alpha) < float(ts.log_alpha)
    ts = ts.replace(hparams=ts.hparams.replace(target_entropy=jnp.float32(10.0)))
    new, _ = jax.jit(opac2.update)(ts, make_batch(), jax.random.PRNGKey(0))
    assert float(new.log_alpha) > float(ts.log_alpha)


def test_default_target_entropy_is_minus_action_size():
    hp = common.as_hparams(sac.HParams())
    assert float(common.target_entropy(hp, 6)) == -6.0
    assert float(common.target_entropy(hp.replace(target_entropy=jnp.float32(-1.5)), 6)) == -1.5


def test_opac2_target_v_is_polyak_average():
    ts = opac2.init(jax.random.PRNGKey(0), OBS, ACT, opac2.Config(hidden=TINY))
    new, _ = jax.jit(opac2.update)(ts, make_batch(), jax.random.PRNGKey(0))
    tau = 0.995
    for t_old, t_new, v in zip(jax.tree.leaves(ts.target_params["v"]), jax.tree.leaves(new.target_params["v"]),
                               jax.tree.leaves(new.params["v"])):
        np.testing.assert_allclose(t_new, tau * t_old + (1 - tau) * v, rtol=1e-5, atol=1e-7)


def test_td3_policy_delay():
    ts = td3.init(jax.random.PRNGKey(0), OBS, ACT, td3.Config(hidden=TINY, policy_delay=2))
    batch, upd = make_batch(), jax.jit(td3.update)
    pis, targets, flags = [ts.params["pi"]], [ts.target_params], []
    for i in range(4):
        ts, m = upd(ts, batch, jax.random.PRNGKey(i))
        pis.append(ts.params["pi"])
        targets.append(ts.target_params)
        flags.append(float(m["actor_updated"]))
    assert flags == [1.0, 0.0, 1.0, 0.0]
    same = lambda a, b: all(bool(jnp.array_equal(x, y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))
    for i, f in enumerate(flags):
        assert same(pis[i], pis[i + 1]) == (f == 0.0)
        assert same(targets[i], targets[i + 1]) == (f == 0.0)


@pytest.mark.parametrize("algo", [opac2, sac, td3], ids=["opac2", "sac", "td3"])
def test_act_bounds_and_modes(algo):
    ts = algo.init(jax.random.PRNGKey(0), OBS, ACT, algo.Config(hidden=TINY))
    obs = 10.0 * jax.random.normal(jax.random.PRNGKey(1), (16, OBS))
    a_sto = algo.act(ts, obs, jax.random.PRNGKey(2), False)
    a_det = algo.act(ts, obs, jax.random.PRNGKey(2), True)
    a_det2 = algo.act(ts, obs, jax.random.PRNGKey(3), True)
    assert a_sto.shape == (16, ACT) and float(jnp.abs(a_sto).max()) <= 1.0
    assert bool(jnp.array_equal(a_det, a_det2)) and not bool(jnp.array_equal(a_sto, a_det))
    traced = jax.jit(lambda d: algo.act(ts, obs, jax.random.PRNGKey(2), d))(jnp.array(True))
    np.testing.assert_allclose(traced, a_det, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("algo", [opac2, sac], ids=["opac2", "sac"])
def test_reset_networks_keeps_alpha(algo):
    ts = algo.init(jax.random.PRNGKey(0), OBS, ACT, algo.Config(hidden=TINY))
    ts, _ = jax.jit(algo.update)(ts, make_batch(), jax.random.PRNGKey(0))
    fresh = algo.reset_networks(ts, jax.random.PRNGKey(9))
    assert float(fresh.log_alpha) == float(ts.log_alpha)
    assert all(bool(jnp.array_equal(a, b)) for a, b in
               zip(jax.tree.leaves(fresh.alpha_opt_state), jax.tree.leaves(ts.alpha_opt_state)))
    for old, new in zip(jax.tree.leaves(ts.params), jax.tree.leaves(fresh.params)):
        if old.size > 2:
            assert not bool(jnp.array_equal(old, new))
    assert all(float(jnp.abs(x).sum()) == 0.0 for x in jax.tree.leaves(fresh.opt_state) if x.dtype == jnp.float32)
