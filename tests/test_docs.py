"""The docs point at things that exist: every relative link, every repository path in backticks and
every test they name (CHANGELOG.md is history and may name what is gone)."""

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TOPS = ("results", "studies", "docs", "tests", "opac2_jax", "envs_mjx", "sweeps")
_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
_PATH = re.compile(r"`((?:%s)/[^`\s]+)`" % "|".join(TOPS))


def _docs() -> list[pathlib.Path]:
    out = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True)
    names = out.stdout.split() if out.returncode == 0 else [str(p.relative_to(ROOT)) for p in ROOT.rglob("*.md")]
    return [ROOT / n for n in names if n != "CHANGELOG.md" and not n.startswith((".", "_"))]


def _missing(doc: pathlib.Path) -> list[str]:
    text = doc.read_text()
    missing = []
    for link in _LINK.findall(text):
        if not link.startswith(("http://", "https://", "mailto:")) and not (doc.parent / link).exists():
            missing.append(link)
    for ref in _PATH.findall(text):
        ref = ref.rstrip(".,:;")
        if any(c in ref for c in "*<>{}$"):
            continue  # a pattern or a placeholder, not one path
        path, _, test = ref.partition("::")
        target = ROOT / path
        if path.endswith("/"):
            target = target.parent  # a folder a command creates: its parent must exist
        if not target.exists():
            missing.append(ref)
        elif test and not re.search(rf"def {re.escape(test.split('[')[0])}\(", target.read_text()):
            missing.append(ref)
    return missing


@pytest.mark.parametrize("doc", _docs(), ids=lambda p: str(p.relative_to(ROOT)))
def test_doc_references_exist(doc):
    assert _missing(doc) == []
