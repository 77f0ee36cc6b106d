"""The member axis sharded over 4 fake CPU devices equals the 1-device run, and resumes."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

from tests.train._util import assert_records_close, comparable, records

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_four_fake_devices(tmp_path):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, str(ROOT / "tests" / "train" / "_sharded_run.py"), str(tmp_path)],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    info = json.loads(res.stdout.strip().splitlines()[-1])
    assert sorted(start for _, start in info["placement"]) == [0, 1, 2, 3]  # one member per shard
    assert len({d for d, _ in info["placement"]}) == 4  # on four different devices
    for k in range(4):
        for kind in ("metrics", "eval"):
            # Sharded vs one device: equal to float tolerance (per-device batching changes last bits).
            assert_records_close(records(tmp_path / "four", k, kind), records(tmp_path / "one", k, kind))
            # Interrupted and resumed while sharded: identical.
            assert comparable(records(tmp_path / "part", k, kind)) == comparable(records(tmp_path / "four", k, kind))
    assert json.loads((tmp_path / "four" / "config.json").read_text())["devices"] == 4
