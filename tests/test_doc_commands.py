"""Every command the docs give parses: each `python train.py ...` and `python -m <project module> ...`
in a doc reaches the end of its argument parsing with exactly the flags written there.

The commands run in one child process in which `argparse` and `tyro` stop right after parsing, so
nothing is trained, simulated or compiled. Placeholders are filled in (a `{a,b}` choice by its first
option, `$VAR` by a name); commands that elide arguments (`...`, `<...>`, `[...]`) are left out."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shlex
import subprocess
import sys

import pytest

from tests.test_docs import ROOT, _docs

_PROJECT_MODULES = ("opac2_jax.", "studies.", "sweeps.")
# A command: `python` or `python3`, then a module or a script, then its arguments up to the end of the
# code span, the table cell, the line or a comment.
_COMMAND = re.compile(r"(?:^|[\s`(;&])python3? ((?:-m [\w.]+)|(?:[\w/]+\.py))([^`|\n#]*)", re.M)
_CHOICE = re.compile(r"\{([^{},]+),[^{}]*\}")
_VAR = re.compile(r"\$\{?(\w+)\}?")
_SPAN = re.compile(r"(?<!`)`([^`]+)`(?!`)")
# Packages a command may need that the test's venv can lack: the Safety-Gymnasium venv's (see
# studies/reference/README.md) and the `playground` extra's. Where one is installed, its commands are checked.
_OPTIONAL = {"safety_gymnasium", "mujoco_playground", "brax"}

# Runs in the child: import each target with argparse and tyro patched to stop once the arguments
# are parsed (for train.py: parsed and validated as a run does first), and report per command
# whether that got through.
_RUNNER = r"""
import argparse, json, runpy, sys, io, contextlib
class Parsed(BaseException):
    pass
_parse_args = argparse.ArgumentParser.parse_args
def parse_args(self, args=None, namespace=None):
    _parse_args(self, args, namespace)
    raise Parsed()
argparse.ArgumentParser.parse_args = parse_args
import tyro
_cli = tyro.cli
def cli(*a, **k):
    cfg = _cli(*a, **k)
    from opac2_jax.run import checks, flags
    if isinstance(cfg, flags.TrainConfig) and cfg.resume is None:  # train.py: its checks before a run
        checks.validate(cfg)
    raise Parsed()
tyro.cli = cli
out = []
for target, argv in json.loads(sys.argv[1]):
    sys.argv = [target] + argv
    err = io.StringIO()
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            if target.endswith(".py"):
                runpy.run_path(target, run_name="__main__")
            else:
                runpy.run_module(target, run_name="__main__", alter_sys=True)
        out.append(["ran", ""])
    except Parsed:
        out.append(["ok", ""])
    except SystemExit as exc:
        out.append(["ok" if exc.code in (0, None) else "exit", f"{exc.code}: {err.getvalue()[-400:]}"])
    except ModuleNotFoundError as exc:
        out.append(["import", exc.name or str(exc)])
    except Exception as exc:
        out.append(["error", f"{type(exc).__name__}: {exc}"])
print(json.dumps(out))
"""


def doc_commands(text: str) -> list[tuple[str, list[str]]]:
    """(module or script, argv) of each project command in a doc's text, placeholders filled in."""
    text = re.sub(r"\\\n\s*", " ", text)  # shell line continuations
    text = _SPAN.sub(lambda m: "`" + " ".join(m.group(1).split()) + "`", text)  # inline code wrapped over lines
    found = []
    for match in _COMMAND.finditer(text):
        target, args = match.group(1), match.group(2).strip()
        target = target[3:] if target.startswith("-m ") else target
        is_module = not target.endswith(".py")
        if is_module and not target.startswith(_PROJECT_MODULES):
            continue
        if not is_module and not (ROOT / target).is_file():
            continue
        if "..." in args or "<" in args or "[" in args:
            continue
        args = _VAR.sub(lambda m: m.group(1).lower(), _CHOICE.sub(lambda m: m.group(1), args))
        found.append((target, shlex.split(args)))
    return found


def all_doc_commands() -> list[tuple[str, list[str]]]:
    """The distinct project commands over every doc, in doc order."""
    seen: dict[str, tuple[str, list[str]]] = {}
    for doc in _docs():
        for target, argv in doc_commands(doc.read_text()):
            seen.setdefault(json.dumps([target, argv]), (target, argv))
    return list(seen.values())


def parse_in_child(commands: list[tuple[str, list[str]]]) -> list[tuple[str, str]]:
    """(status, detail) per command, from one child process running `_RUNNER` over them all."""
    out = subprocess.run([sys.executable, "-c", _RUNNER, json.dumps(commands)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.returncode == 0, out.stderr[-2000:]
    return [tuple(r) for r in json.loads(out.stdout.strip().splitlines()[-1])]


def test_command_extraction_fills_placeholders_and_skips_elisions() -> None:
    text = ("run `python train.py --algo {opac2,sac,td3} --out $SCRATCH/x` and\n"
            "    python -m studies.trainer.scaling runs/a \\\n        --members 8 --out s.json   # note\n"
            "| `python -m opac2_jax.render runs/PointGoal2__opac2__... --out r.gif` |\n"
            "see `python -m studies.envs.benchmark --envs CarGoal2 --physics\niterations=11` there\n"
            "python -m pytest -q tests\n")
    assert doc_commands(text) == [
        ("train.py", ["--algo", "opac2", "--out", "scratch/x"]),
        ("studies.trainer.scaling", ["runs/a", "--members", "8", "--out", "s.json"]),
        ("studies.envs.benchmark", ["--envs", "CarGoal2", "--physics", "iterations=11"]),
    ]


def test_every_doc_command_parses() -> None:
    commands = all_doc_commands()
    assert len(commands) >= 40, "the docs' command extraction found too few commands"
    targets = {t for t, _ in commands}
    assert {"train.py", "opac2_jax.analysis", "sweeps.run", "studies.envs.benchmark"} <= targets
    results = parse_in_child(commands)
    failures = [f"python {'-m ' * (not t.endswith('.py'))}{t} {shlex.join(a)} -> {status} {detail}"
                for (t, a), (status, detail) in zip(commands, results)
                if status != "ok" and not (status == "import" and detail in _OPTIONAL
                                           and importlib.util.find_spec(detail) is None)]
    assert failures == []
    assert sum(status == "ok" for status, _ in results) >= 40


@pytest.mark.parametrize("argv", [["--algo", "nope"], ["--no-such-flag", "1"]])
def test_the_runner_reports_a_bad_command(argv: list[str]) -> None:
    [(status, _)] = parse_in_child([("train.py", argv)])
    assert status != "ok"
