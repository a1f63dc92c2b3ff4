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


#: The slowest test files (tens of seconds each), run first: the suite is spread over the
#: cores a file at a time (pyproject: --dist loadfile), and a long file handed out last kept
#: one worker busy while the others sat idle (the web viewer's, ~85 s, came last).
SLOW_FIRST = (
    "tests/viz/test_web_viewer.py",
    "tests/recording/test_fuzz_reader.py",
    "tests/learn/test_learner.py",
    "tests/sim/test_sweep.py",
    "tests/sim/test_ray_backend.py",
    "tests/sim/test_ray_backend_stop.py",
    "tests/sim/test_pool.py",
    "tests/learn/test_verification.py",
    "tests/vision/test_detect.py",
    "tests/cli/test_learn_cli.py",
)


def pytest_configure(config: pytest.Config) -> None:
    import summary_check  # the reader's trial summaries checked against the messages, always

    summary_check.install()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))  # stable
