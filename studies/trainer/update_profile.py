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
    counts = loop_launches(compiled.as_text())
    row = {"algo": algo_name, "members": members, "us_per_update": best / n_updates * 1e6, "compile_s": compile_s,
           "launches_per_update": sum(counts.values()), "launches_by_op": counts}
    if trace_dir is not None:
        logdir = trace_dir / f"{algo_name}_{members}_{precision}"
        with jax.profiler.trace(str(logdir), create_perfetto_trace=True):
            jax.block_until_ready(compiled(*args))
        try:
            row["trace"] = summarise_trace(_trace_events(logdir), n_updates)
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
                             "compiled_with": len(runnable), **row})
                print(json.dumps({k: v for k, v in rows[-1].items() if k != "launches_by_op"}), flush=True)
            write_rows("studies.trainer.update_profile", a, rows, skipped)  # a cut-short run keeps its rows
    if skipped:
        print(f"budget of {a.budget_s:g} s reached: left out {len(skipped)} rows "
              f"({sorted({r['members'] for r in skipped})} members)", flush=True)
    write_rows("studies.trainer.update_profile", a, rows, skipped)


if __name__ == "__main__":
    main()
