"""`--backend ray`: the same trials as Ray tasks give the same trial table (a local Ray
instance on 127.0.0.1)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (extra piflog[ray])")

from piflog.model import Grid  # noqa: E402
from piflog.recording import open_dataset  # noqa: E402
from piflog.sim.run_config import SweepConfig  # noqa: E402
from piflog.sim.sweep import run_sweep  # noqa: E402

COLUMNS = [
    "key",
    "seed",
    "success",
    "d",
    "max_hole_force_n",
    "max_crate_force_n",
    "crate_noise_pos_mm",
]


def test_ray_backend_matches_local(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a private local instance, not a cluster
    config = SweepConfig.new(Grid.parse("x=-5|0|3.5,phi=-10|10"), reps=2, seed=21)
    local = run_sweep(config, tmp_path / "local", workers=1)
    remote = run_sweep(config, tmp_path / "ray", workers=2, backend="ray")
    assert remote.complete == local.complete == 12
    assert not ray.is_initialized()  # the instance it started is stopped again
    a = open_dataset(tmp_path / "local").trials().select(COLUMNS).sort("key")
    b = open_dataset(tmp_path / "ray").trials().select(COLUMNS).sort("key")
    assert a.equals(b)
    shards = sorted(f.name for f in (tmp_path / "ray").glob("*.mcap"))
    # one per actor, and one per run an actor took over at the end
    assert shards[:2] == ["shard-000.mcap", "shard-001.mcap"] and len(shards) <= 4, shards
    assert open_dataset(tmp_path / "ray").warnings == []
    assert os.environ.get("RAY_USAGE_STATS_ENABLED") == "0"
