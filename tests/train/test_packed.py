"""Several tasks in one program: each member learns exactly what it learns alone.

The packed trainer zero-pads observations to the widest task's and widens every first layer with
zero input rows; these tests hold it to the single-task trainer member by member.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax import networks
from opac2_jax.algos import ALGORITHMS
from opac2_jax.testing.toy_env import ToyPointGoal
from opac2_jax.training.evaluation import Evaluator, PackedEvaluator
from opac2_jax.training.loop import LoopSpec, TaskBlock, Trainer

SPEC = LoopSpec(num_envs=2, utd=2, batch_size=8, buffer_size=128, val_buffer_size=16, val_every=5,
                initial_steps=8, update_after=8, chunk_iterations=12)
NARROW, WIDE = ToyPointGoal(), ToyPointGoal(extra_obs=2)


def _hparams(algo, betas):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *[algo.HParams().replace(beta=jnp.float32(b)) for b in betas])


def _first_layer_rows(tree, obs_size: int, width: int):
    """The packed member's first-layer kernels cut back to the task's own observation rows."""
    def cut(path, x):
        if not networks._is_first_layer(path):
            return x
        return jnp.concatenate([x[..., :obs_size, :], x[..., width:, :]], axis=-2)
    return jax.tree_util.tree_map_with_path(cut, tree)


def _padded_rows(tree, obs_size: int, width: int) -> list[np.ndarray]:
    return [np.asarray(x[..., obs_size:width, :]) for path, x in jax.tree_util.tree_leaves_with_path(tree)
            if networks._is_first_layer(path)]


def _close(a, b, what: str) -> None:
    for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-5, atol=2e-6,
                                   err_msg=f"{what} {jax.tree_util.keystr(path)}")


def test_widened_network_computes_what_the_narrow_one_does():
    algo = ALGORITHMS["sac"]
    cfg = algo.Config(hidden=(16, 16))
    ts = algo.init(jax.random.PRNGKey(3), 3, 1, cfg, algo.HParams())
    wide = networks.widen_inputs(ts, 3, 7).replace(obs_size=7)
    obs = jax.random.normal(jax.random.PRNGKey(4), (5, 3))
    act = jnp.linspace(-1, 1, 5)[:, None]
    _close(algo.q_estimate(wide, networks.pad_observations(obs, 7), act), algo.q_estimate(ts, obs, act), "Q")
    det = algo.act(wide, networks.pad_observations(obs, 7), jax.random.PRNGKey(0), True)
    np.testing.assert_allclose(det, algo.act(ts, obs, jax.random.PRNGKey(0), True), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="cannot widen"):
        networks.widen_inputs(ts, 3, 2)


@pytest.mark.parametrize("name, configs", [
    ("sac", None),
    # Appendix B: a state-dependent σ on one task, the free vector on the other, in one program.
    ("opac2", (dict(state_dependent_std=False), dict(state_dependent_std=True))),
])
def test_packed_members_learn_what_they_learn_alone(name, configs):
    algo = ALGORITHMS[name]
    base = algo.Config(hidden=(16, 16))
    cfg_n, cfg_w = ((base, base) if configs is None
                    else tuple(dataclasses.replace(base, **c) for c in configs))
    betas_n, betas_w = [0.1, 0.2], [0.05]
    keys = jax.random.split(jax.random.PRNGKey(11), 3)

    packed = Trainer([TaskBlock(NARROW, 2, cfg_n, "narrow"), TaskBlock(WIDE, 1, cfg_w, "wide")], algo, base, SPEC)
    state = packed.init(keys, _hparams(algo, betas_n + betas_w))
    state, per_iter = packed.chunk(state)
    alone = []
    for env, cfg, ks, betas in ((NARROW, cfg_n, keys[:2], betas_n), (WIDE, cfg_w, keys[2:], betas_w)):
        single = Trainer(env, algo, cfg, SPEC)
        st, rows = single.chunk(single.init(ks, _hparams(algo, betas)))
        alone.append((env.observation_size, st.members, rows))

    assert packed.obs_width == WIDE.observation_size
    assert np.all(np.asarray(per_iter["updates"]) > 0)  # the comparison covers real gradient steps
    start = 0
    for obs_size, st, rows in alone:
        stop = start + st.buffer.size.shape[0]
        mine = jax.tree.map(lambda x: x[start:stop], state.members.train)
        for part in ("params", "target_params"):
            got = getattr(mine, part)
            if configs is not None and part == "params":  # the σ form a member never reads is dropped
                got = dict(got, pi=_own_std_form(got["pi"], getattr(st.train, part)["pi"]))
            _close(_first_layer_rows(got, obs_size, packed.obs_width), getattr(st.train, part), part)
            assert all(np.all(r == 0) for r in _padded_rows(getattr(mine, part), obs_size, packed.obs_width))
        assert set(per_iter) == set(rows)
        for k, v in rows.items():  # episode figures, losses, α, Q statistics of the chunk
            np.testing.assert_allclose(np.asarray(per_iter[k][start:stop]), np.asarray(v), rtol=2e-4, atol=1e-5,
                                       err_msg=k)
        np.testing.assert_allclose(np.asarray(state.members.buffer.data.obs[start:stop, :, :obs_size]),
                                   np.asarray(st.buffer.data.obs), rtol=1e-6, atol=1e-7)
        start = stop


def _own_std_form(packed_pi, own_pi):
    """A PER_MEMBER policy's parameters in the layout of the member's own σ form."""
    pi = dict(packed_pi)
    if "log_std" not in own_pi:
        pi.pop("log_std")
        return pi
    mlp = dict(pi["MLP_0"])
    last = max(mlp, key=lambda n: int(n.split("_")[-1]))
    half = own_pi["MLP_0"][last]["kernel"].shape[-1]
    mlp[last] = {k: v[..., :half] for k, v in mlp[last].items()}
    pi["MLP_0"] = mlp
    return pi


def test_packed_evaluation_matches_each_tasks_own():
    algo = ALGORITHMS["sac"]
    cfg = algo.Config(hidden=(16, 16))
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    packed = Trainer([TaskBlock(NARROW, 2), TaskBlock(WIDE, 1)], algo, cfg, SPEC)
    state, _ = packed.chunk(packed.init(keys, _hparams(algo, [0.1, 0.1, 0.05])))
    eval_keys = jax.random.split(jax.random.PRNGKey(9), 3)
    got = PackedEvaluator(packed.blocks, algo, episodes=2, q_error_horizon=10, batch_size=4).evaluate(
        state.members.train, state.members.val_buffer, eval_keys)
    for (start, stop), env in zip(packed.member_slices, (NARROW, WIDE)):
        rows = lambda t: jax.tree.map(lambda x: x[start:stop], t)  # noqa: E731
        own = Evaluator(env, algo, episodes=2, q_error_horizon=10, batch_size=4, obs_width=packed.obs_width)
        want = own.evaluate(rows(state.members.train), rows(state.members.val_buffer), eval_keys[start:stop])
        for k, v in want.items():
            np.testing.assert_allclose(np.asarray(got[k][start:stop]), np.asarray(v), rtol=1e-5, err_msg=k)
    assert {"diag/mc_return", "diag/q_mean"} <= set(got)


class _TwoActions(ToyPointGoal):
    """The toy with a second, ignored action: a task of another action size."""

    @property
    def action_size(self) -> int:
        return 2


def test_mixed_action_sizes_and_settings_are_refused():
    algo = ALGORITHMS["sac"]
    cfg = algo.Config(hidden=(16, 16))
    with pytest.raises(ValueError, match="share the action size; got narrow 1, two 2"):
        Trainer([TaskBlock(NARROW, 1, name="narrow"), TaskBlock(_TwoActions(), 1, name="two")], algo, cfg, SPEC)
    with pytest.raises(ValueError, match="differ in hidden"):
        Trainer([TaskBlock(NARROW, 1, cfg), TaskBlock(WIDE, 1, algo.Config(hidden=(8,)))], algo, cfg, SPEC)
