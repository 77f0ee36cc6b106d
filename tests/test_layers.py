"""The layers import downward only: envs_mjx, then opac2_jax's library modules, algos, training,
run, report and the entry points (docs/CONTRACTS.md §0). Read from every module's imports (ast),
the lazy ones inside functions included, so nothing is imported to check it."""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Lowest first; a module of opac2_jax not named here is a library module of layer 1.
LAYERS = {"envs_mjx": 0, "opac2_jax.algos": 2, "opac2_jax.training": 3, "opac2_jax.testing": 3,
          "opac2_jax.run": 4, "opac2_jax.report": 5, "opac2_jax": 6, "opac2_jax.analysis": 6,
          "opac2_jax.plot": 6, "opac2_jax.render": 6}


def _module(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def layer(name: str) -> int:
    """The layer of module `name`: its longest prefix in LAYERS (1 for opac2_jax's other modules)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in LAYERS:
            return 1 if prefix == "opac2_jax" and n < len(parts) else LAYERS[prefix]
    raise AssertionError(f"{name} is outside the layers")


def imports(path: pathlib.Path) -> list[tuple[int, str]]:
    """(line, module) of every project module `path` imports: `from a import b` names a.b where b
    is a module, else a."""
    name = _module(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            found += [(node.lineno, f"{base}.{a.name}" if _is_module(f"{base}.{a.name}") else base)
                      for a in node.names]
    return [(line, m) for line, m in found if m.split(".")[0] in ("envs_mjx", "opac2_jax")]


def _modules() -> list[pathlib.Path]:
    return sorted([*ROOT.glob("envs_mjx/**/*.py"), *ROOT.glob("opac2_jax/**/*.py")])


def test_no_import_runs_up_a_layer():
    upward = [f"{p.relative_to(ROOT)}:{line} imports {m}" for p in _modules() for line, m in imports(p)
              if layer(m) > layer(_module(p))]
    assert not upward, "\n".join(upward)


def test_the_env_package_and_the_trainer_below_run_stand_alone():
    """The two rules by name: envs_mjx imports nothing of opac2_jax; algos and training nothing of run."""
    for path in _modules():
        name = _module(path)
        for line, target in imports(path):
            assert not (name.startswith("envs_mjx") and target.startswith("opac2_jax")), (path, line, target)
            if name.startswith(("opac2_jax.algos", "opac2_jax.training")):
                assert not target.startswith(("opac2_jax.run", "opac2_jax.report")), (path, line, target)


def test_the_check_sees_lazy_and_relative_imports():
    """The parser finds an import inside a function, and `from opac2_jax.run import folder` as the module."""
    src = ROOT / "opac2_jax" / "training" / "checkpoint.py"
    names = {m for _, m in imports(src)}
    assert "opac2_jax.training.run_files" in names and layer("opac2_jax.run.folder") == 4
    assert layer("opac2_jax.buffer") == 1 and layer("opac2_jax") == 6
