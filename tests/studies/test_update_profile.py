"""The update profile's launch counter and trace summary, on programs and traces whose answer is known."""

import jax
import jax.numpy as jnp
import numpy as np

from studies.trainer.update_profile import (compiled_side_by_side, error_row, jax_precision, loop_launches,
                                            summarise_trace)


def test_loop_launches_counts_only_the_loop_body():
    def body(c, _):
        c = jnp.tanh(c @ c) + 1.0  # one matmul and one elementwise tail per iteration
        return c, None

    prog = jax.jit(lambda x: jax.lax.scan(body, jnp.sin(x), None, length=7)[0])
    counts = loop_launches(prog.lower(jnp.ones((8, 8))).compile().as_text())
    assert 1 <= sum(counts.values()) <= 6, counts  # the body's few kernels, counted once, not 7 times
    straight = jax.jit(lambda x: jnp.tanh(x @ x))
    assert loop_launches(straight.lower(jnp.ones((8, 8))).compile().as_text()) == {}


def test_summarise_trace_reads_only_the_device_streams():
    meta = [{"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/device:GPU:0"}},
            {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/host:CPU"}},
            {"ph": "M", "name": "thread_name", "pid": 1, "tid": 7, "args": {"name": "Stream #13(Compute)"}},
            {"ph": "M", "name": "thread_name", "pid": 1, "tid": 8, "args": {"name": "XLA Ops"}},
            {"ph": "M", "name": "thread_name", "pid": 2, "tid": 9, "args": {"name": "python"}}]
    kernels = [{"ph": "X", "pid": 1, "tid": 7, "name": n, "dur": d} for n, d in (("gemm", 4.0), ("fusion", 1.0)) * 10]
    noise = [{"ph": "X", "pid": 1, "tid": 8, "name": "op", "dur": 50.0}, {"ph": "X", "pid": 2, "tid": 9, "name": "py", "dur": 9.0}]
    out = summarise_trace(meta + kernels + noise, n_updates=10)
    assert out["kernels_per_update"] == 2.0
    assert out["busy_us_per_update"] == 5.0
    assert out["top_kernels_us_per_update"] == {"gemm": 4.0, "fusion": 1.0}


def test_programs_compile_side_by_side_in_order():
    shapes = [(4, 4), (8, 8), (2, 2)]
    with jax.default_matmul_precision(jax_precision("bf16")):  # lowered at a train.py precision name
        programs = [jax.jit(lambda x: x @ x).lower(jnp.ones(s)) for s in shapes]
    assert jax_precision("tf32") == "TF32_TF32_F32" and jax_precision("highest") == "highest"
    compiled = compiled_side_by_side(programs)
    for shape, (executable, seconds) in zip(shapes, compiled):
        np.testing.assert_allclose(np.asarray(executable(jnp.full(shape, 2.0))), np.full(shape, 4.0 * shape[0]))
        assert seconds > 0


class _Refused:
    """A lowered program whose compile the backend refuses, as XLA refuses a dot algorithm it lacks."""

    def compile(self):
        raise RuntimeError("UNIMPLEMENTED: no TF32 dot here\nmore detail")


def test_a_program_the_backend_cannot_compile_gives_its_error_in_place():
    good = jax.jit(lambda x: x + 1).lower(jnp.ones(3))
    (ok, _), (bad, seconds) = compiled_side_by_side([good, _Refused()])
    np.testing.assert_allclose(np.asarray(ok(jnp.zeros(3))), np.ones(3))
    assert isinstance(bad, RuntimeError) and seconds >= 0
    assert error_row("main", "opac2", 5, "tf32", bad) == {
        "label": "main", "precision": "tf32", "algo": "opac2", "members": 5,
        "error": "RuntimeError: UNIMPLEMENTED: no TF32 dot here"}
