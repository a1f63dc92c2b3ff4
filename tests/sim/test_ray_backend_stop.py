"""`--backend ray` stopped by SIGTERM: no traceback, every shard closed, the resume line (a local
Ray instance on 127.0.0.1, the real CLI in its own process group)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="Ray is not installed (extra piflog[ray])")

from mcap.reader import make_reader

from piflog.recording import open_dataset

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_sigterm_stops_a_ray_sweep_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "ray"
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)  # a private local instance, not a cluster
    proc = subprocess.Popen(
        [sys.executable, "-m", "piflog.cli.main", "record", "sim",
         "--grid", "x=-10:10:5,phi=-20:20:10", "--reps", "2", "--seed", "4",
         "--backend", "ray", "--workers", "2", "-o", str(out)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        try:
            if open_dataset(out).trials().height >= 4:
                break
        except Exception:  # folder or shards not there yet
            continue
    assert proc.poll() is None, "the sweep ended before it could be stopped"
    os.killpg(proc.pid, signal.SIGTERM)  # as a service manager stops the command and its children
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr
    assert "Traceback" not in stderr and "SIGTERM received" not in stderr, stderr
    # Ray's own log stays off the command's output ("INFO worker.py:... -- Started a local Ray
    # instance." leaked before)
    assert "INFO" not in stderr and "Ray instance" not in stderr, stderr
    assert f"resume with: piflog record sim --resume -o {out}" in stderr
    for shard in sorted(out.glob("shard-*.mcap")):
        with open(shard, "rb") as f:  # mcap's own reader: each shard has its summary
            assert sum(1 for _ in make_reader(f).iter_messages()) > 0
    assert open_dataset(out).warnings == []
