"""Same config and seed -> identical metrics; hyperparameter members equal separate runs."""

from __future__ import annotations

from tests.train._util import TOY, TOY_GROUP, assert_records_close, comparable, records, run_train

pytestmark = TOY_GROUP


def test_same_seed_same_metrics(tmp_path):
    for name in ("a", "b"):
        assert run_train("--algo", "opac2", *TOY, "--total-steps", "1000", "--out", str(tmp_path / name)) == 0
    for kind in ("metrics", "eval"):
        assert comparable(records(tmp_path / "a", 0, kind)) == comparable(records(tmp_path / "b", 0, kind))


def test_hparam_members_match_separate_runs(tmp_path):
    """--lr 1e-3,3e-3 runs two members in one vmap; each equals a run with that single value.

    Equal to float tolerance, not bitwise: XLA batches the vmapped matmuls differently from the
    unbatched ones, and training amplifies last-bit differences (after ~300 updates, discrete outcomes such
    as a hazard crossing can flip), so this compares the first 100 updates."""
    args = ["--algo", "td3", *TOY, "--total-steps", "500", "--checkpoint-every", "0"]
    assert run_train(*args, "--lr", "1e-3,3e-3", "--out", str(tmp_path / "both")) == 0
    for k, lr in enumerate(("1e-3", "3e-3")):
        assert run_train(*args, "--lr", lr, "--out", str(tmp_path / lr)) == 0
        assert_records_close(records(tmp_path / "both", k), records(tmp_path / lr, 0))
    j0, j1 = records(tmp_path / "both", 0)[-1], records(tmp_path / "both", 1)[-1]
    assert j0["loss/q"] != j1["loss/q"]
