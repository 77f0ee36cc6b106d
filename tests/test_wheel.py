"""The built wheel holds the two libraries and the robot models, and nothing else: no study, test,
sweep runner or data file (studies/, results/ and tests/ stay in the repository)."""

import pathlib
import shutil
import subprocess
import sys
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("envs_mjx", "opac2_jax")
SKIP = {".git", "results", "runs", "build", "__pycache__", ".pytest_cache"}  # never read by the build


def _setuptools_builds_pep639() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 77  # the SPDX `license` string


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory) -> set[str]:
    if not _setuptools_builds_pep639():
        pytest.skip("building offline needs setuptools>=77 (in the `test` extra)")
    src = tmp_path_factory.mktemp("src") / "repo"
    shutil.copytree(ROOT, src, ignore=lambda d, names: [n for n in names if n in SKIP or n.startswith(
        (".venv", ".jax_cache")) or n.endswith(".egg-info")])
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                           "-q", "-w", str(out), str(src)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    (whl,) = out.glob("*.whl")
    with zipfile.ZipFile(whl) as z:
        return set(z.namelist())


def test_wheel_holds_only_the_libraries(wheel_names):
    files = [n for n in wheel_names if not n.split("/")[0].endswith(".dist-info")]
    assert {n.split("/")[0] for n in files} == set(PACKAGES), sorted(files)
    data = [n for n in files if pathlib.PurePosixPath(n).suffix not in (".py", ".xml")]
    assert data == [], data  # no JSON, log, Markdown, npz or shell script
    assert not [n for n in wheel_names if "/robots/" not in n and n.endswith(".xml")]


def test_wheel_holds_every_library_module_and_robot_model(wheel_names):
    expected = {p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    expected |= {f"envs_mjx/robots/{r}.xml" for r in ("point", "car", "doggo")}
    assert expected <= wheel_names, sorted(expected - wheel_names)
