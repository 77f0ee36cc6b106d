"""The loop profile's attribution of kernels to the loop's named scopes, on programs and traces whose answer is known."""

import jax
import jax.numpy as jnp

from studies.trainer.loop_profile import instruction_scopes, launches_by_scope, scope_of, trace_by_scope


def test_scope_of_takes_the_innermost_loop_part():
    assert scope_of("jit(_iterations)/while/body/updates/vmap(update)/while/body/dot_general") == "updates/update"
    assert scope_of("jit(_iterations)/while/body/updates/cond/vmap(sample)/random_bits") == "updates/sample"
    assert scope_of("jit(_iterations)/while/body/env_step/vmap(step)/add") == "env_step"
    assert scope_of("jit(_iterations)/while/body/updates/select_n") == "updates"
    # "update" alone, outside "updates", is not the loop's update part
    assert scope_of("jit(f)/update/add") == "loop"
    assert scope_of("jit(_iterations)/while/body/add") == "loop"


def _scoped_program():
    def body(c, _):
        with jax.named_scope("act"):
            a = jnp.tanh(c @ c)
        with jax.named_scope("env_step"):
            c = jnp.sin(a) * 2.0 + c
        return c, None
    return jax.jit(lambda x: jax.lax.scan(body, x, None, length=5)[0]).lower(jnp.ones((16, 16))).compile().as_text()


def test_launches_and_instructions_are_charged_to_their_scope():
    hlo = _scoped_program()
    counts = launches_by_scope(hlo)
    assert counts.get("act", 0) >= 1 and set(counts) <= {"act", "env_step", "loop"}, counts
    scopes = instruction_scopes(hlo)
    assert "act" in scopes.values()
    # kernel names spell an instruction's dots as underscores
    dotted = next(n for n in scopes if "." in n)
    assert scopes[dotted.replace(".", "_")] == scopes[dotted]


def test_trace_by_scope_charges_device_kernels_per_iteration():
    meta = [{"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/device:GPU:0"}},
            {"ph": "M", "name": "thread_name", "pid": 1, "tid": 7, "args": {"name": "Stream #13(Compute)"}}]
    kernels = [{"ph": "X", "pid": 1, "tid": 7, "name": "loop_fusion_3", "dur": 2.0},  # matched by kernel name
               {"ph": "X", "pid": 1, "tid": 7, "name": "sm90_gemm", "dur": 6.0, "args": {"hlo_op": "custom-call.1"}},
               {"ph": "X", "pid": 1, "tid": 7, "name": "mystery", "dur": 1.0}] * 4
    scopes = {"loop_fusion.3": "env_step", "loop_fusion_3": "env_step", "custom-call.1": "updates/update"}
    out = trace_by_scope(meta + kernels, scopes, iterations=2)
    assert out["us_per_iteration"] == {"updates/update": 12.0, "env_step": 4.0, "unattributed": 2.0}
    assert out["kernels_per_iteration"]["env_step"] == 2.0
    assert out["busy_us_per_iteration"] == 18.0
    assert out["unattributed_kernel_names"] == {"mystery": 4}
