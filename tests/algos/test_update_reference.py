"""The fp32 updates compute what they computed when tests/fixtures/update_reference.npz was written.

A change to how the learners store parameters or how their programs are compiled (flat buffers,
batched passes, other fusions) must leave every number of the train state where it was, within
float tolerance: a summation order may change, an algorithm may not. Each learner runs UPDATES
updates of two vmapped members (seeds 0 and 1, the paper's hyperparameters) on a fixed batch, and
every float leaf of the train state after them, with the last update's metrics, is summarised by its
sum, its sum of magnitudes and a few entries at fixed positions.

Rewrite the fixture only for a change that is meant to change the numbers, and say why in the
commit: `python -m tests.algos.test_update_reference --write`.
"""

from __future__ import annotations

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax.algos import ALGORITHMS
from tests.algos.helpers import make_batch

FIXTURE = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "update_reference.npz"
OBS, ACT, BATCH, HIDDEN, UPDATES, ENTRIES = 12, 2, 64, (32, 32), 4, 6
# Host-to-host float differences (vector width, summation order) stay near 1e-6 relative through
# four Adam steps; a changed computation moves these numbers by far more.
RTOL, ATOL = 1e-4, 1e-5


def _run(name: str):
    """The train state and metrics of two members after UPDATES updates at fp32."""
    algo = ALGORITHMS[name]
    batch = make_batch(seed=3, batch=BATCH, obs=OBS, act=ACT)

    def member(key):
        k_init, k_up = jax.random.split(key)
        ts = algo.init(k_init, OBS, ACT, algo.Config(hidden=HIDDEN, batch_size=BATCH))
        return jax.lax.scan(lambda t, k: algo.update(t, batch, k), ts, jax.random.split(k_up, UPDATES))

    keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 1)])
    with jax.default_matmul_precision("highest"):
        return jax.jit(jax.vmap(member))(keys)


def summary(name: str) -> dict[str, np.ndarray]:
    """{leaf path: [sum, sum of |x|, ENTRIES entries]} of the train state and the last metrics."""
    ts, metrics = _run(name)
    tree = {"state": ts, "metrics": jax.tree.map(lambda m: m[:, -1], metrics)}
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        x = np.asarray(leaf)
        if not np.issubdtype(x.dtype, np.floating):
            continue
        flat = x.astype(np.float64).ravel()
        picks = flat[np.linspace(0, flat.size - 1, ENTRIES).astype(int)]
        out[f"{name}{jax.tree_util.keystr(path)}"] = np.concatenate([[flat.sum(), np.abs(flat).sum()], picks])
    return out


def write() -> None:
    """Rewrite the fixture from the current code."""
    rows = {}
    for name in ALGORITHMS:
        rows.update(summary(name))
    np.savez_compressed(FIXTURE, **rows)
    print(f"wrote {len(rows)} leaves to {FIXTURE}")


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_the_update_computes_what_the_fixture_holds(name):
    with np.load(FIXTURE) as ref:
        expected = {k: ref[k] for k in ref.files if k.startswith(f"{name}[") or k.startswith(f"{name}.")}
    got = summary(name)
    assert sorted(got) == sorted(expected), "the train state's leaves differ from the fixture's"
    off = [k for k in got if not np.allclose(got[k], expected[k], rtol=RTOL, atol=ATOL, equal_nan=True)]
    assert not off, f"{len(off)} of {len(got)} leaves moved, e.g. {off[0]}: {got[off[0]]} against {expected[off[0]]}"


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python -m tests.algos.test_update_reference --write")
    write()
