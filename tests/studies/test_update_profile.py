"""The update profile's launch counter and trace summary, on programs and traces whose answer is known."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from opac2_jax.algos import common
from studies.trainer.update_profile import (compiled_side_by_side, error_row, gemm_flops, gemm_flops_by_step,
                                            jax_precision, launches_by_step, loop_launches, lowered_update, step_flops,
                                            step_of, summarise_trace, time_by_step)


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


def _scoped_program():
    """A scanned two-step update whose steps are named as the learners name theirs."""
    def body(w, _):
        with common.step("Q"):
            w = w - 0.1 * jax.grad(lambda v: jnp.mean(jnp.tanh(v @ v) ** 2))(w)
        with common.step("pi"):
            w = w * jnp.exp(-jnp.sum(w @ w))
        return w, None

    return jax.jit(lambda w: jax.lax.scan(body, w, None, length=4)[0]).lower(jnp.ones((8, 8))).compile().as_text()


def test_each_launch_is_given_the_step_it_computes():
    assert step_of('%f = f32[2] fusion(%a), metadata={op_name="jit(run)/while/body/step_V/jvp(v_loss)/dot_general"}') == "V"
    assert step_of('%f = f32[2] fusion(%a), metadata={op_name="jit(run)/while/body/step_Q/transpose(jvp())/step_pi/mul"}') == "pi"
    assert step_of('%g = f32[2] fusion(%a), metadata={op_name="jit(run)/while/body/gather"}') == "other"
    assert step_of("%copy.1 = f32[2]{0} copy(%a)") == "unnamed"
    hlo = _scoped_program()
    steps = launches_by_step(hlo)
    assert {"Q", "pi"} <= set(steps) and sum(steps.values()) == sum(loop_launches(hlo).values())


def test_time_by_step_matches_kernels_to_their_instructions():
    hlo = "\n".join([
        "%body (p: f32[2]) -> f32[2] {",
        '  %gemm_fusion_dot.5 = f32[2] fusion(%p), kind=kCustom, metadata={op_name="jit(run)/while/body/step_Q/dot_general"}',
        '  ROOT %loop_add_fusion.2 = f32[2] fusion(%p), kind=kLoop, metadata={op_name="jit(run)/while/body/step_target/add"}',
        "}",
        "ENTRY %main (x: f32[2]) -> f32[2] {",
        "  ROOT %while.1 = f32[2] while(%x), condition=%cond, body=%body",
        "}"])
    meta = [{"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/device:GPU:0"}},
            {"ph": "M", "name": "thread_name", "pid": 1, "tid": 7, "args": {"name": "Stream #13(Compute)"}}]
    kernels = [{"ph": "X", "pid": 1, "tid": 7, "name": "gemm_fusion_dot_5", "dur": 8.0},  # XLA's kernel name
               {"ph": "X", "pid": 1, "tid": 7, "name": "void add_kernel<32>", "dur": 2.0,
                "args": {"hlo_op": "loop_add_fusion.2"}},  # named through the trace's hlo_op
               {"ph": "X", "pid": 1, "tid": 7, "name": "sm80_xmma_gemm_f32f32_cublas", "dur": 4.0}]
    assert time_by_step(meta + kernels * 2, hlo, n_updates=2) == {"Q": 8.0, "unmatched": 4.0, "target": 2.0}


@pytest.mark.parametrize("algo,steps", [("opac2", {"Q", "V", "pi", "alpha", "target"}), ("sac", {"Q", "pi", "alpha"}),
                                        ("td3", {"Q", "pi"})])
def test_every_step_of_each_learner_is_named_in_its_compiled_update(algo, steps):
    """Each learner names the steps of its pseudocode (`common.step`), and they survive XLA's
    optimisation: the profile can give each step its kernels. (A step XLA fuses into another's
    kernel, as TD3's target move into its policy step, counts with that step.)"""
    lowered, _ = lowered_update(algo, 2, 2)
    by_step = launches_by_step(lowered.compile().as_text())
    assert steps <= set(by_step), by_step


def test_gemm_flops_counts_the_loop_bodys_matmuls_once_each():
    """A 3-member batched (16x32)@(32x8) and an (8x4)@(4x6) GEMM per iteration: 2 * out size * contracted."""
    def body(c, _):
        a, b, x, y = c  # every operand changes each iteration, so no matmul leaves the loop
        y = y + jnp.sum(jnp.einsum("mik,mkj->mij", a, b)) + jnp.sum(x @ jnp.ones((4, 6)))
        return (jnp.sin(a), jnp.cos(b), jnp.tanh(x), y), None

    args = (jnp.ones((3, 16, 32)), jnp.ones((3, 32, 8)), jnp.ones((8, 4)), jnp.zeros(()))
    prog = jax.jit(lambda *c: jax.lax.scan(body, c, None, length=5)[0][3] + jnp.sum(c[2] @ jnp.ones((4, 100))))
    flops = gemm_flops(prog.lower(*args).compile().as_text())
    assert flops == 2 * 3 * 16 * 8 * 32 + 2 * 8 * 6 * 4  # the matmul outside the loop is not counted


def test_gemm_flops_reads_cublas_calls_and_gemm_fusions():
    hlo = "\n".join([
        "%triton_gemm (p0: f32[5,256,60], p1: f32[5,60,256]) -> f32[5,256,256] {",
        "  %p0 = f32[5,256,60]{2,1,0} parameter(0)",
        "  %p1 = f32[5,60,256]{2,1,0} parameter(1)",
        "  ROOT %dot.1 = f32[5,256,256]{2,1,0} dot(%p0, %p1), lhs_batch_dims={0}, lhs_contracting_dims={2}, "
        "rhs_batch_dims={0}, rhs_contracting_dims={1}",
        "}",
        "%body (t: (f32[5,256,60], f32[5,60,256], f32[256,256])) -> (f32[5,256,60], f32[5,60,256], f32[256,256]) {",
        "  %t = (f32[5,256,60]{2,1,0}, f32[5,60,256]{2,1,0}, f32[256,256]{1,0}) parameter(0)",
        "  %a = f32[5,256,60]{2,1,0} get-tuple-element(%t), index=0",
        "  %b = f32[5,60,256]{2,1,0} get-tuple-element(%t), index=1",
        "  %w = f32[256,256]{1,0} get-tuple-element(%t), index=2",
        "  %gemm_fusion_dot.1 = f32[5,256,256]{2,1,0} fusion(%a, %b), kind=kCustom, calls=%triton_gemm",
        '  %cublas-gemm.3 = (f32[256,256]{1,0}, s8[4194304]{0}) custom-call(%w, %w), custom_call_target="__cublas$gemm", '
        'backend_config={"gemm_backend_config":{"dot_dimension_numbers":{"lhs_contracting_dimensions":["1"],'
        '"rhs_contracting_dimensions":["0"],"lhs_batch_dimensions":[],"rhs_batch_dimensions":[]}}}',
        "  ROOT %r = (f32[5,256,60]{2,1,0}, f32[5,60,256]{2,1,0}, f32[256,256]{1,0}) tuple(%a, %b, %w)",
        "}",
        "ENTRY %main (x: (f32[5,256,60], f32[5,60,256], f32[256,256])) -> (f32[5,256,60], f32[5,60,256], f32[256,256]) {",
        "  %x = (f32[5,256,60]{2,1,0}, f32[5,60,256]{2,1,0}, f32[256,256]{1,0}) parameter(0)",
        "  ROOT %while.1 = (f32[5,256,60]{2,1,0}, f32[5,60,256]{2,1,0}, f32[256,256]{1,0}) while(%x), condition=%cond, body=%body",
        "}"])
    assert gemm_flops(hlo) == 2 * 5 * 256 * 256 * 60 + 2 * 256 * 256 * 256


def test_gemm_flops_by_step_splits_the_traced_matmuls_by_step():
    def body(w, _):
        with common.step("Q"):
            w = w - 0.1 * jax.grad(lambda v: jnp.sum(v @ v))(w)  # forward 1 GEMM, backward 2
        with common.step("pi"):
            w = w + jnp.sum(w @ w.T)
        return w, None

    run = jax.vmap(lambda w: jax.lax.scan(body, w, None, length=3)[0])
    by_step = gemm_flops_by_step(jax.make_jaxpr(run)(jnp.ones((2, 8, 8))))
    one = 2 * 2 * 8 * 8 * 8  # one 8x8x8 GEMM of each of the two vmapped members
    assert by_step == {"Q": 3 * one, "pi": one}


def test_the_learners_matmuls_are_all_inside_their_steps_and_xla_only_removes_some():
    """OPAC² at one member: every traced GEMM belongs to a step, and the compiled program computes
    at most what the trace asks for (XLA drops repeated passes), and not much less."""
    by_step = step_flops("opac2", 1)
    assert set(by_step) == {"Q", "V", "pi", "alpha"}
    lowered, _ = lowered_update("opac2", 1, 2)
    compiled = gemm_flops(lowered.compile().as_text())
    assert 0.8 * sum(by_step.values()) <= compiled <= sum(by_step.values())
