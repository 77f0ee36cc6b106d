"""The physics engines behind an env: MJX's JAX engine and MuJoCo Warp, behind one small interface.

Both take the same compiled `mujoco.MjModel`. The env carries its physics state as a pytree whose
every leaf has the batch axes of the env state, so the trainer can reshape, shard and checkpoint it
like any other array. For the JAX engine that pytree is the `mjx.Data` itself. MuJoCo Warp shares its
contact and constraint pools between all worlds of a vmapped call (one pool of `naconmax`
contacts, not one per world); those pools are scratch space, rebuilt by every forward pass, so
the Warp engine keeps them out of the carried state (`WarpState`) and puts the empty template's pools
back before each call.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import mujoco
from flax import struct
from mujoco import mjx

IMPLS = ("jax", "warp", "auto")

# mujoco_warp's OverflowType bits that mean the results of a step are wrong: constraint rows (NEFC,
# NJMAX_NNZ) or contacts (BROADPHASE, NARROWPHASE, CCD) that did not fit their buffers.
WARP_OVERFLOW_BITS = (1 << 0) | (1 << 1) | (1 << 2) | (1 << 3) | (1 << 4)


@functools.cache
def warp_available() -> bool:
    """True where warp-lang imports and MJX can run its Warp engine."""
    try:
        import mujoco.mjx.warp as mjxw
    except ImportError:
        return False
    return bool(getattr(mjxw, "WARP_INSTALLED", False))


def resolve_impl(impl: str) -> str:
    """'auto' is 'warp' on a CUDA GPU where warp-lang imports, else 'jax'."""
    if impl not in IMPLS:
        raise ValueError(f"unknown physics impl {impl!r}; valid: {', '.join(IMPLS)}")
    if impl == "auto":
        return "warp" if jax.default_backend() == "gpu" and warp_available() else "jax"
    if impl == "warp" and not warp_available():
        raise ValueError("impl='warp' needs warp-lang: pip install -e '.[warp]'")
    return impl


@struct.dataclass
class WarpState:
    """The per-world part of a Warp engine `mjx.Data`: public fields and the batched Warp fields."""

    public: dict[str, jax.Array]
    impl: dict[str, jax.Array]

    def __getattr__(self, name: str) -> Any:
        public = object.__getattribute__(self, "public")
        if name in public:
            return public[name]
        raise AttributeError(name)


class JaxEngine:
    """MJX's JAX engine: every candidate contact pair is evaluated on every substep."""

    name = "jax"

    def __init__(self, mj_model: mujoco.MjModel):
        self.model = mjx.put_model(mj_model, impl="jax")
        self._data0 = mjx.make_data(self.model, impl="jax")

    def template(self) -> mjx.Data:
        """The model's empty `mjx.Data`, which resets fill in."""
        return self._data0

    def full(self, state: Any) -> mjx.Data:
        return state

    def carried(self, data: mjx.Data) -> Any:
        return data

    def forward(self, data: mjx.Data) -> mjx.Data:
        return mjx.forward(self.model, data)

    def substeps(self, data: mjx.Data, n: int, before: Callable[[mjx.Data], mjx.Data]) -> mjx.Data:
        """n mj_steps then a final mj_forward, as n + 1 forwards so the program holds one forward."""

        def body(i, d):
            live = i < n  # the loop index is never batched, so cond stays lazy
            d = jax.lax.cond(live, before, lambda x: x, d)
            d = mjx.forward(self.model, d)
            return jax.lax.cond(live, self._integrate, lambda x: x, d)

        return jax.lax.fori_loop(0, n + 1, body, data)

    def _integrate(self, data: mjx.Data) -> mjx.Data:
        if self.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST:
            return mjx.implicit(self.model, data)
        return mjx.euler(self.model, data)

    def overflow(self, data: mjx.Data) -> jax.Array:
        return jnp.zeros((), jnp.bool_)  # fixed-size contact and constraint arrays: nothing is dropped

    def robot_contacts(self, data: mjx.Data, robot: jax.Array, labels: jax.Array, num_labels: int) -> jax.Array:
        """Contacts between a robot geom and a non-robot geom, per label of the other geom.

        Every candidate pair has a slot; the touching ones have dist < 0."""
        c = data._impl.contact
        return _count(c.geom, c.dist < 0, robot, labels, num_labels)


class WarpEngine:
    """MuJoCo Warp through MJX: only touching pairs make contacts, and the solver stops at convergence.

    `naconmax` is the contact pool of one vmapped call (all worlds together), `njmax` the constraint
    rows of one world. A step whose contacts or rows did not fit sets `overflow`, which the env reports
    in `metrics["physics_overflow"]` (the trainer stops on it) instead of dropping contacts silently."""

    name = "warp"

    def __init__(self, mj_model: mujoco.MjModel, naconmax: int, njmax: int):
        model = mjx.put_model(mj_model, impl="warp")
        # Print only the overflows that make a step wrong (they are also reported per world); the
        # iteration caps are chosen settings (docs/fidelity.md), not errors.
        self.model = model.replace(opt=model.opt.replace(
            _impl=model.opt._impl.replace(warn_overflow=WARP_OVERFLOW_BITS)))
        self.naconmax, self.njmax = int(naconmax), int(njmax)
        self._data0 = mjx.make_data(mj_model, impl="warp", naconmax=self.naconmax, njmax=self.njmax)
        from mujoco.mjx.warp import types as wtypes

        self._shared = frozenset(wtypes.DATA_NON_VMAP)
        self._public = tuple(f for f in self._data0.__dataclass_fields__ if f != "_impl")
        self._batched = tuple(f for f in self._data0._impl.__dataclass_fields__
                              if f not in self._shared and f != "_jax_token")

    def template(self) -> mjx.Data:
        """The model's empty `mjx.Data` with the shared pools, which resets fill in."""
        return self._data0

    def full(self, state: WarpState) -> mjx.Data:
        impl = self._data0._impl.replace(**state.impl)
        return self._data0.replace(**state.public, _impl=impl)

    def carried(self, data: mjx.Data) -> WarpState:
        return WarpState(public={f: getattr(data, f) for f in self._public},
                         impl={f: getattr(data._impl, f) for f in self._batched})

    def forward(self, data: mjx.Data) -> mjx.Data:
        return mjx.forward(self.model, data)

    def substeps(self, data: mjx.Data, n: int, before: Callable[[mjx.Data], mjx.Data]) -> mjx.Data:
        """n mj_steps then a final mj_forward, as Safety Gym steps."""
        data = jax.lax.fori_loop(0, n, lambda _, d: mjx.step(self.model, before(d)), data)
        return mjx.forward(self.model, data)

    def overflow(self, data: mjx.Data) -> jax.Array:
        return (data._impl.overflow & WARP_OVERFLOW_BITS) != 0

    def robot_contacts(self, data: mjx.Data, robot: jax.Array, labels: jax.Array, num_labels: int) -> jax.Array:
        """As `JaxEngine.robot_contacts`, read through this world's constraint rows.

        The contact pool is shared by all worlds; a world's own contacts are the ones its rows
        point at (`efc_id`), and each contact's rows are contiguous, so its first row stands for it."""
        w = data._impl
        rows = jnp.arange(self.njmax)
        kind = w.efc__type
        is_contact = (kind >= _CONTACT_TYPES[0]) & (kind <= _CONTACT_TYPES[-1]) & (rows < w.nefc)
        first = is_contact & ((rows == 0) | (w.efc__id != jnp.roll(w.efc__id, 1)) | (kind != jnp.roll(kind, 1)))
        return _count(w.contact__geom[w.efc__id], first, robot, labels, num_labels)


_CONTACT_TYPES = tuple(sorted(int(t) for t in (mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS,
                                               mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL,
                                               mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC)))


def _count(geoms: jax.Array, active: jax.Array, robot: jax.Array, labels: jax.Array, num_labels: int) -> jax.Array:
    """Active contacts with exactly one robot geom, summed by the label of the other geom (SG's cost loop)."""
    g1, g2 = geoms[:, 0], geoms[:, 1]
    r1, r2 = robot[g1], robot[g2]
    other = jnp.where(r1, labels[g2], labels[g1])
    hit = active & (r1 ^ r2)
    return jax.ops.segment_sum(hit.astype(jnp.float32), other, num_segments=num_labels)


def make_engine(impl: str, mj_model: mujoco.MjModel, naconmax: int, njmax: int):
    """The engine for a resolved impl ('jax' or 'warp')."""
    if impl == "warp":
        return WarpEngine(mj_model, naconmax, njmax)
    if impl == "jax":
        return JaxEngine(mj_model)
    raise ValueError(f"impl must be resolved to 'jax' or 'warp', got {impl!r}")
