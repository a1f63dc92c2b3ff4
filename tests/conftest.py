"""Shared test setup: Rerun telemetry off, a temporary folder per test, the CLI runner."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("CI", "1")  # Rerun's analytics stay off in tests
os.environ.setdefault("RERUN_ANALYTICS", "false")

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = ROOT / "schemas"


@pytest.fixture
def run_cli():
    """Run ``piflog ARGS`` in a subprocess, as a user would; returns the CompletedProcess."""

    def run(
        *args: str, input: str | None = None, timeout: float = 600
    ) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "piflog.cli.main", *args],
            capture_output=True,
            text=True,
            input=input,
            timeout=timeout,
            cwd=ROOT,
        )

    return run
