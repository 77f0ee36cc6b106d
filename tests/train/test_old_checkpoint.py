"""Runs written by an earlier version of the trainer still resume, and exactly.

tests/fixtures/run_before_packing/ holds two toy runs (OPAC² and TD3, one member each) stopped at
their step-250 checkpoint by the trainer as it was before a program could hold several tasks. A
resume of each must restore the old state's leaves as they are and go on exactly as a fresh,
uninterrupted run of the same config does today: its records, those the old run wrote up to the
checkpoint and those the resume adds, are the fresh run's, bit for bit on the CPU (jax version and
architecture) that wrote the fixture, to float tolerance elsewhere.
"""

from __future__ import annotations

import json
import pathlib
import platform
import shutil

import jax
import jaxlib
import pytest

from tests.train._util import TOY, TOY_GROUP, assert_records_close, comparable, records, run_train

pytestmark = TOY_GROUP

FIXTURES = pathlib.Path(__file__).resolve().parents[1] / "fixtures" / "run_before_packing"
# Record fields the trainer added after the fixture was written: absent from the old run's records.
ADDED_SINCE = ("train/episode_exceptions",)


def _as_old(fresh: list[dict], old: list[dict]) -> list[dict]:
    """The fresh run's records without the fields added since, where the old run's record lacks them."""
    return [{k: v for k, v in w.items() if k in g or k not in ADDED_SINCE} for g, w in zip(old, fresh)]


def _same_platform() -> bool:
    made = json.loads((FIXTURES / "made_with.json").read_text())
    return (made["jax"], made["jaxlib"], made["machine"]) == (jax.__version__, jaxlib.__version__, platform.machine())


# Both resumes cross the start of the updates (step 400), so the restored networks and optimizer
# states are trained on; TD3's ends early (its programs are those of the signal tests' runs).
@pytest.mark.parametrize("algo,end", [("opac2", 1000), ("td3", 750)])
def test_a_checkpoint_of_the_earlier_trainer_resumes_exactly(tmp_path, algo, end):
    old = tmp_path / "old"
    shutil.copytree(FIXTURES / algo, old)
    assert run_train("--resume", str(old), "--total-steps", str(end), "--no-progress") == 0
    fresh = tmp_path / "fresh"
    assert run_train("--algo", algo, *TOY, "--checkpoint-every", "250", "--total-steps", str(end),
                     "--out", str(fresh)) == 0
    steps = list(range(250, end + 1, 250))
    assert [r["step"] for r in records(old, 0)] == steps  # the old record at 250, then the resume's
    assert [r["step"] for r in records(old, 0, "eval")] == list(range(500, end + 1, 500)) + ([end] if end % 500 else [])
    for kind in ("metrics", "eval"):
        got = records(old, 0, kind)
        want = _as_old(records(fresh, 0, kind), got)
        if _same_platform():
            assert comparable(got) == comparable(want), kind
        else:
            assert_records_close(got, want)
    assert sorted(int(p.name) for p in (old / "checkpoints").iterdir() if p.name.isdigit())[-1] == end
