"""The start-up reads as its phases: no function of opac2_jax/run is longer than 80 lines, and
train.py's argv comes back to a file it has left at most 8 times on its way to the compile phase
(how it is counted: docs/CONTRACTS.md §0)."""

from __future__ import annotations

import ast
import functools
import pathlib
import sys

from tests.train._util import ROOT, TOY_GROUP, run_train

LONGEST = 80
MOST_REVISITS = 8


def test_no_function_of_the_run_layer_is_longer_than_80_lines():
    long = []
    for path in sorted((ROOT / "opac2_jax" / "run").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > LONGEST:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}: {lines} lines")
    assert not long, "\n".join(long)


@functools.lru_cache(maxsize=None)
def _project_file(filename: str) -> str | None:
    """The repository path of a source file of train.py, opac2_jax or envs_mjx (None otherwise)."""
    try:
        path = pathlib.Path(filename).resolve().relative_to(ROOT)
    except ValueError:
        return None
    return str(path) if path.suffix == ".py" and path.parts[0] in ("train.py", "opac2_jax", "envs_mjx") else None


class _Reached(BaseException):
    """The trace reached the compile phase."""


def argv_stays(argv: list[str], stop: str = "compile") -> list[str]:
    """The files train.py's `argv` passes through, one entry a stay: on each call of a project
    function that receives the argv in one of its forms (the argv list, a TrainConfig, a RunPlan) as
    an argument other than `self`, the callee's file, where it differs from the last one noted."""
    from opac2_jax.run.flags import TrainConfig
    from opac2_jax.run.plan import RunPlan

    stays: list[str] = []

    def carries(frame) -> bool:
        code = frame.f_code
        names = code.co_varnames[:code.co_argcount + code.co_kwonlyargcount]
        values = [frame.f_locals.get(n) for n in names if n != "self"]
        return any(isinstance(v, (TrainConfig, RunPlan)) or (isinstance(v, list) and v == argv) for v in values)

    def profile(frame, event, arg) -> None:
        if event != "call" or (file := _project_file(frame.f_code.co_filename)) is None:
            return
        if file == "opac2_jax/run/launch.py" and frame.f_code.co_name == stop:
            raise _Reached
        if carries(frame) and (not stays or stays[-1] != file):
            stays.append(file)

    sys.setprofile(profile)
    try:
        run_train(*argv)
    except _Reached:
        pass
    finally:
        sys.setprofile(None)
    return stays


def revisits(stays: list[str]) -> int:
    """Stays in a file the argv had been in before."""
    return len(stays) - len(set(stays))


@TOY_GROUP
def test_the_argv_passes_through_the_start_up_without_coming_back_often(tmp_path):
    argv = ["--algo", "sac", "--env", "ToyPointGoal", "--num-envs", "5", "--chunk-steps", "250",
            "--total-steps", "500", "--no-progress", "--out", str(tmp_path / "run")]
    stays = argv_stays(argv)
    assert stays[:2] == ["train.py", "opac2_jax/run/launch.py"], stays
    assert "opac2_jax/run/build.py" in stays  # the trace reached the build phase
    assert revisits(stays) <= MOST_REVISITS, " -> ".join(stays)
