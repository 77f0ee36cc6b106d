"""Where one update's time goes on the device (a script, not a test): µs per update, the kernels the
compiled update launches, and, from a device trace, how many ran and how long the device was busy.

    python -m studies.trainer.update_profile --algos opac2 --members 5 --out profile.json
    XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL python -m studies.trainer.update_profile ...

The timing is `studies.trainer.benchmark`'s scanned-update program. The launch count is read from the
optimised HLO of that program's loop body: every instruction outside fusion bodies that runs as its
own kernel (fusions, library calls such as cuBLAS, copies) in one iteration, i.e. one update (a loop
nested in the body counts once). With `--trace DIR` the same program runs once under `jax.profiler`
and the perfetto trace is summarised: kernels per update and their summed duration. Busy time well
under wall time means the update is bound by launches, not by arithmetic.

Both are also given by the update's steps (Q, V, pi, alpha, target, and the noise draws and checks
around them): each algorithm names its steps in the compiled program (`opac2_jax.algos.common.step`),
so every instruction's metadata says which step of the paper's pseudocode it computes.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import os
import pathlib
import re
import time
from typing import Iterator

import jax
import numpy as np
from jax.extend import core as jax_core

from opac2_jax.algos.common import STEP_SCOPE
from studies.trainer.benchmark import update_program

# Instructions that never launch a kernel of their own.
_FREE = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "while", "conditional", "call",
         "after-all", "opt-barrier", "partition-id", "replica-id", "copy-start", "copy-done"}
# The opcode: the first bare lower-case word followed by "(" after the result's type.
_OP = re.compile(r"(?<![\w%.-])([a-z][a-z0-9-]*)\(")
# Control flow that runs a computation's instructions as launches (a fusion's `calls=` does not).
_CONTROL = re.compile(r"(?:body|condition|true_computation|false_computation|to_apply)=%?([\w.-]+)"
                      r"|branch_computations=\{([^}]*)\}")


def _computations(hlo: str) -> tuple[dict[str, list[str]], str]:
    """Each computation's instruction lines, and the entry computation's name."""
    comps, entry, name = {}, "", None
    for line in hlo.splitlines():
        if line and not line.startswith(" ") and "{" in line:
            head = line.split("(")[0].split()
            name = head[-1].lstrip("%") if head else None
            if line.startswith("ENTRY"):
                entry = name
            comps[name] = []
        elif name is not None and "=" in line:
            comps[name].append(line)
    return comps, entry


def launch_lines(hlo: str) -> Iterator[tuple[str, str, int]]:
    """(opcode, instruction line, loop depth) of every kernel-launching instruction of the program,
    each once; depth counts the while bodies around it (fusion bodies and reduction regions belong to
    their launch)."""
    comps, entry = _computations(hlo)
    seen, todo = set(), [(entry, 0)]
    while todo:
        name, depth = todo.pop()
        if name in seen or name not in comps:
            continue
        seen.add(name)
        for line in comps[name]:
            m = _OP.search(line, line.index("=") + 1)
            if m is None:
                continue
            op = m.group(1)
            if op in ("while", "conditional", "call"):
                for edge in _CONTROL.finditer(line):
                    names = [edge.group(1)] if edge.group(1) else [
                        c.strip().lstrip("%") for c in edge.group(2).split(",")]
                    todo += [(n, depth + edge.group(0).startswith("body")) for n in names]
            elif op not in _FREE:
                yield op, line, depth


# An update step's name in an instruction's metadata (`opac2_jax.algos.common.step`).
_STEP = re.compile(rf"/{re.escape(STEP_SCOPE)}([A-Za-z0-9]+)(?=/|$)")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.-]+)\s*=")


def step_of(line: str) -> str:
    """The update step (Q, V, pi, alpha, target, noise, checks) an HLO instruction line belongs to,
    read from its metadata's name stack; "other" outside any step (the batch sampling, the loop),
    "unnamed" where XLA made the instruction itself and gave it no metadata (layout copies, say)."""
    m = _OP_NAME.search(line)
    if m is None:
        return "unnamed"
    steps = _STEP.findall(m.group(1))
    return steps[-1] if steps else "other"


def launches_by_step(hlo: str) -> dict[str, int]:
    """Kernel-launching instructions of one loop iteration, by the update step they belong to."""
    return dict(collections.Counter(step_of(line) for _, line, depth in launch_lines(hlo) if depth > 0))


def _plain(name: str) -> str:
    """An instruction or kernel name with its punctuation made uniform (XLA names a fusion's kernel
    after the fusion, "." written as "_")."""
    return re.sub(r"\W", "_", name.lstrip("%"))


def time_by_step(events: list[dict], hlo: str, n_updates: int) -> dict:
    """Device µs per update by update step: each kernel of the GPU's stream lines is matched to its
    HLO instruction (the trace's `hlo_op`, else the kernel's name) and so to its step. Library
    kernels (cuBLAS) that name no instruction count as "unmatched"."""
    steps = {}
    for _, line, _depth in launch_lines(hlo):
        m = _INSTRUCTION.match(line)
        if m:
            steps[_plain(m.group(1))] = step_of(line)
    out: dict[str, float] = collections.defaultdict(float)
    for e in device_kernels(events):
        op = (e.get("args") or {}).get("hlo_op") or e.get("name", "")
        out[steps.get(_plain(op), "unmatched")] += float(e.get("dur", 0.0)) / n_updates
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


_CALLED = re.compile(r"(?:body|condition|true_computation|false_computation|to_apply|calls)=%?([\w.-]+)"
                     r"|branch_computations=\{([^}]*)\}")
_SHAPED = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.-]+)\s*=\s*\(?\s*[a-z][a-z0-9]*\[([0-9,]*)\]")
_GEMM_ARGS = re.compile(r"(?<![\w-])(?:dot|custom-call)\(([^)]*)\)")
_CONTRACTING = re.compile(r'lhs_contracting_dims=\{([0-9,]*)\}|"lhs_contracting_dimensions":\[([^\]]*)\]')


def _ints(text: str) -> list[int]:
    return [int(t.strip().strip('"')) for t in text.split(",") if t.strip().strip('"')]


def _loop_computations(comps: dict[str, list[str]], entry: str) -> set[str]:
    """The computations that run inside a while body: the bodies and all they call, fusions included."""
    inside, todo, seen = set(), [(entry, False)], set()
    while todo:
        name, in_loop = todo.pop()
        if (name, in_loop) in seen or name not in comps:
            continue
        seen.add((name, in_loop))
        if in_loop:
            inside.add(name)
        for line in comps[name]:
            for edge in _CALLED.finditer(line):
                names = [edge.group(1)] if edge.group(1) else [c.strip().lstrip("%") for c in edge.group(2).split(",")]
                todo += [(n, in_loop or edge.group(0).startswith("body")) for n in names]
    return inside


_GEMM_CALLS = ("__cublas$gemm", "__cublas$lt$matmul")  # cuBLAS's GEMM custom-call targets


def gemm_flops(hlo: str) -> float:
    """Matmul FLOPs of one loop iteration (one update) of a compiled program: 2 x the output's size x
    the contracted size, for every dot of the loop body (on a GPU also those inside XLA's GEMM
    fusions) and every cuBLAS GEMM call. What the program computes, whatever kernels run it."""
    comps, entry = _computations(hlo)
    total = 0.0
    for name in _loop_computations(comps, entry):
        shapes = {m.group(1): _ints(m.group(2)) for m in map(_SHAPED.match, comps[name]) if m}
        for line in comps[name]:
            op = _OP.search(line, line.index("=") + 1)
            if op is None or not (op.group(1) == "dot" or (op.group(1) == "custom-call"
                                                           and any(t in line for t in _GEMM_CALLS))):
                continue
            args, result, contracting = _GEMM_ARGS.search(line), _SHAPED.match(line), _CONTRACTING.search(line)
            lhs = shapes.get(args.group(1).split(",")[0].split()[-1].lstrip("%")) if args else None
            if result is None or contracting is None or lhs is None:
                raise ValueError(f"cannot read the GEMM's sizes: {line.strip()[:200]}")
            dims = _ints(contracting.group(1) if contracting.group(1) is not None else contracting.group(2))
            total += 2.0 * float(np.prod(_ints(result.group(2)))) * float(np.prod([lhs[d] for d in dims]))
    return total


def _sub_jaxprs(params: dict) -> Iterator:
    for value in params.values():
        for x in value if isinstance(value, (tuple, list)) else (value,):
            if isinstance(x, jax_core.ClosedJaxpr):
                yield x.jaxpr
            elif isinstance(x, jax_core.Jaxpr):
                yield x


def gemm_flops_by_step(jaxpr) -> dict[str, float]:
    """Matmul FLOPs by update step that the traced program asks for (its dot_generals, each under the
    name stack of the calls around it), before XLA removes repeated ones: the algorithm's own split
    of the arithmetic, which the compiled program's metadata keeps only in part."""
    out: dict[str, float] = collections.defaultdict(float)

    def walk(j, stack: str) -> None:
        for eqn in j.eqns:
            here = f"{stack}/{eqn.source_info.name_stack}"
            if eqn.primitive.name == "dot_general":
                (contract, _), _ = eqn.params["dimension_numbers"]
                lhs, result = eqn.invars[0].aval.shape, eqn.outvars[0].aval.shape
                steps = _STEP.findall(here)
                out[steps[-1] if steps else "other"] += 2.0 * float(np.prod(result)) * float(
                    np.prod([lhs[d] for d in contract]))
            for sub in _sub_jaxprs(eqn.params):
                walk(sub, here)

    walk(jaxpr.jaxpr if isinstance(jaxpr, jax_core.ClosedJaxpr) else jaxpr, "")
    return dict(sorted(out.items()))


def loop_launches(hlo: str) -> dict[str, int]:
    """Kernel-launching instructions by opcode in one iteration of the program's loops: the while
    bodies and what they run (a loop nested in the body counts once)."""
    return dict(collections.Counter(op for op, _, depth in launch_lines(hlo) if depth > 0))


def _trace_events(logdir: pathlib.Path) -> list[dict]:
    files = sorted(logdir.rglob("*.trace.json.gz"))
    if not files:
        raise FileNotFoundError(f"no perfetto trace under {logdir}")
    with gzip.open(files[-1], "rt") as f:
        data = json.load(f)
    return data["traceEvents"] if isinstance(data, dict) else data


def device_kernels(events: list[dict]) -> list[dict]:
    """The kernel events of a perfetto trace: complete events on a GPU process's stream lines."""
    procs = {e["pid"]: e.get("args", {}).get("name", "") for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e["tid"]): e.get("args", {}).get("name", "") for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    device = {p for p, n in procs.items() if "GPU" in n or "/device:" in n}
    return [e for e in events if e.get("ph") == "X" and e.get("pid") in device
            and threads.get((e["pid"], e.get("tid")), "").lower().startswith("stream")]


def summarise_trace(events: list[dict], n_updates: int) -> dict:
    """Kernels per update, device-busy µs per update and the costliest kernels, from the GPU stream lines."""
    kernels = device_kernels(events)
    by_name = collections.defaultdict(float)
    for e in kernels:
        by_name[e.get("name", "?")] += float(e.get("dur", 0.0))
    top = sorted(by_name.items(), key=lambda kv: -kv[1])[:12]
    return {"kernels_per_update": len(kernels) / n_updates,
            "busy_us_per_update": sum(float(e.get("dur", 0.0)) for e in kernels) / n_updates,
            "top_kernels_us_per_update": {k: v / n_updates for k, v in top}}


def jax_precision(name: str) -> str:
    """The jax_default_matmul_precision value of a --precision name (train.py's --matmul-precision names).
    XLA's own names need nothing of opac2_jax, so a run against an older version (BASE) takes them."""
    if name in ("highest", "high", "default"):
        return name
    from opac2_jax.training.precision import resolve
    return resolve(name)


def step_flops(algo_name: str, members: int) -> dict[str, float]:
    """Matmul FLOPs per update by step of `update_program` (`gemm_flops_by_step` of its jaxpr)."""
    run, args = update_program(algo_name, members, 1)
    return gemm_flops_by_step(jax.make_jaxpr(run)(*args))


def lowered_update(algo_name: str, members: int, n_updates: int, precision: str = "highest"):
    """(lowered program, its arguments): `update_program` with its matmuls at `precision`."""
    run, args = update_program(algo_name, members, n_updates)
    with jax.default_matmul_precision(jax_precision(precision)):
        return jax.jit(run).lower(*args), args


def profile(algo_name: str, members: int, n_updates: int, trace_dir: pathlib.Path | None,
            precision: str = "highest") -> dict:
    """One row: µs per update (best of 3), compile seconds, launch counts, and the trace summary."""
    lowered, args = lowered_update(algo_name, members, n_updates, precision)
    t = time.perf_counter()
    compiled = lowered.compile()
    return measure(algo_name, members, n_updates, compiled, args, time.perf_counter() - t, trace_dir, precision)


def measure(algo_name: str, members: int, n_updates: int, compiled, args, compile_s: float,
            trace_dir: pathlib.Path | None, precision: str = "highest") -> dict:
    """The row of a compiled update program (`profile`), timed here."""
    jax.block_until_ready(compiled(*args))
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    hlo = compiled.as_text()
    counts = loop_launches(hlo)
    row = {"algo": algo_name, "members": members, "us_per_update": best / n_updates * 1e6, "compile_s": compile_s,
           "launches_per_update": sum(counts.values()), "launches_by_op": counts,
           "launches_by_step": launches_by_step(hlo)}
    try:  # the arithmetic, and the rate the card ran it at
        flops = gemm_flops(hlo)
        row["gemm_gflop_per_update"] = flops / 1e9
        row["gemm_tflop_per_s"] = flops / (row["us_per_update"] * 1e-6) / 1e12
    except (ValueError, IndexError) as err:  # a GEMM form this reader does not know: the row keeps its times
        row["gemm_error"] = str(err)
    if trace_dir is not None:
        logdir = trace_dir / f"{algo_name}_{members}_{precision}"
        with jax.profiler.trace(str(logdir), create_perfetto_trace=True):
            jax.block_until_ready(compiled(*args))
        try:
            events = _trace_events(logdir)
            row["trace"] = {**summarise_trace(events, n_updates), "us_by_step": time_by_step(events, hlo, n_updates)}
        except (FileNotFoundError, KeyError, ValueError) as err:
            row["trace"] = {"error": f"{type(err).__name__}: {err}"}
    return row


PRECISION_NAMES = ("highest", "high", "default", "tf32", "bf16")  # train.py's --matmul-precision


def add_common_args(p: argparse.ArgumentParser, several_precisions: bool = False) -> None:
    """The options every profile study shares: precision, trace folder, label and output file."""
    if several_precisions:
        p.add_argument("--precision", default="highest",
                       help=f"comma list of {', '.join(PRECISION_NAMES)} (train.py's --matmul-precision names)")
    else:
        p.add_argument("--precision", default="highest", choices=PRECISION_NAMES,
                       help="matmul precision of the whole program, train.py's names ('default' is TF32 on "
                            "recent NVIDIA cards)")
    p.add_argument("--trace", type=pathlib.Path, default=None, help="also trace one timed call into this folder")
    p.add_argument("--label", default="", help="a name for this code or configuration, stored in each row")
    p.add_argument("--out", required=True)


def write_rows(module: str, a: argparse.Namespace, rows: list[dict], skipped: list[dict] | None = None) -> None:
    """The rows with the command, XLA flags, card and jax version, as `a.out`'s JSON; `skipped`: the
    rows a time budget left out."""
    out = {"command": f"python -m {module} " + " ".join(
               f"--{k.replace('_', '-')} {v}" for k, v in vars(a).items() if v not in (None, "")),
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "device_kind": jax.devices()[0].device_kind,
           "jax": jax.__version__, "rows": rows}
    if skipped:
        out["skipped"] = skipped
    with open(a.out, "w") as f:
        json.dump(out, f, indent=2)


def dot_errors(precisions: list[str]) -> dict[str, float | None]:
    """Each precision's fingerprint on this card (`opac2_jax.training.precision.dot_error`: ~2e-7 fp32,
    ~3e-4 TF32, ~2e-3 bf16), so a row shows the precision that really ran; None where it cannot run."""
    out: dict[str, float | None] = {}
    for name in precisions:
        try:
            from opac2_jax.training.precision import dot_error
            out[name] = dot_error(name)
        except (ImportError, ValueError, RuntimeError):
            out[name] = None
    return out


def error_row(label: str, algo: str, members: int, precision: str, err: Exception) -> dict:
    """The row of a program that did not lower, compile or run: its exception's first line."""
    return {"label": label, "precision": precision, "algo": algo, "members": members,
            "error": f"{type(err).__name__}: {(str(err).splitlines() or [''])[0]}"}


def compiled_side_by_side(programs: list) -> list[tuple[object, float]]:
    """(executable, seconds) of each lowered program, compiled in threads at once (XLA compiles outside
    the GIL), so that a sweep of shapes and precisions spends the compile time of about one. A program
    the backend cannot compile gives its exception in place of the executable."""
    from concurrent.futures import ThreadPoolExecutor

    def timed(lowered):
        t = time.perf_counter()
        try:
            return lowered.compile(), time.perf_counter() - t
        except (ValueError, RuntimeError) as err:  # e.g. a dot algorithm the backend has no kernel for
            return err, time.perf_counter() - t

    with ThreadPoolExecutor(max_workers=max(1, len(programs))) as pool:
        return list(pool.map(timed, programs))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", default="opac2")
    p.add_argument("--members", default="5")
    p.add_argument("--updates", type=int, default=1000, help="updates per timed scan")
    p.add_argument("--budget-s", type=float, default=0.0,
                   help="start no member count past this many seconds (0: no limit); the rows left out are listed")
    add_common_args(p, several_precisions=True)
    a = p.parse_args()
    precisions = a.precision.split(",")
    for name in precisions:
        if name not in PRECISION_NAMES:
            p.error(f"--precision {name!r}: choose from {', '.join(PRECISION_NAMES)}")
    errors = dot_errors(precisions)
    rows, skipped, t0 = [], [], time.perf_counter()
    for name in a.algos.split(","):
        for m in (int(x) for x in a.members.split(",")):
            if a.budget_s and time.perf_counter() - t0 > a.budget_s:
                skipped += [{"algo": name, "members": m, "precision": prec} for prec in precisions]
                continue
            # Every precision of one shape compiled at once, then timed one after the other.
            programs, runnable = [], []

            def failed(prec: str, err: Exception) -> None:
                rows.append(error_row(a.label, name, m, prec, err))
                print(json.dumps(rows[-1]), flush=True)

            for prec in precisions:
                try:
                    programs.append(lowered_update(name, m, a.updates, prec))
                    runnable.append(prec)
                except (ValueError, RuntimeError) as err:  # a precision this backend has no matmul for
                    failed(prec, err)
            compiled = compiled_side_by_side([lowered for lowered, _ in programs])
            try:  # the same at every precision
                by_step = {k: v / 1e9 for k, v in step_flops(name, m).items()}
            except (ValueError, IndexError, KeyError) as err:  # the rows keep their times
                by_step = {"error": f"{type(err).__name__}: {err}"}
            for prec, (_, args), (executable, compile_s) in zip(runnable, programs, compiled):
                if isinstance(executable, Exception):
                    failed(prec, executable)
                    continue
                try:
                    row = measure(name, m, a.updates, executable, args, compile_s, a.trace, prec)
                except RuntimeError as err:  # out of device memory, say
                    failed(prec, err)
                    continue
                rows.append({"label": a.label, "precision": prec, "dot_rel_err": errors[prec],
                             "compiled_with": len(runnable), **row, "gemm_gflop_by_step": by_step})
                print(json.dumps({k: v for k, v in rows[-1].items() if k != "launches_by_op"}), flush=True)
            write_rows("studies.trainer.update_profile", a, rows, skipped)  # a cut-short run keeps its rows
    if skipped:
        print(f"budget of {a.budget_s:g} s reached: left out {len(skipped)} rows "
              f"({sorted({r['members'] for r in skipped})} members)", flush=True)
    write_rows("studies.trainer.update_profile", a, rows, skipped)


if __name__ == "__main__":
    main()
