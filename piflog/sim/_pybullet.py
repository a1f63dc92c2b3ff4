"""pybullet, imported without its build-time banner (it writes one line to stderr on import,
which would break the CLI's one-line error messages)."""

from __future__ import annotations

import os
import sys


def _quiet_import() -> object:
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet


_quiet_import()

import pybullet as p  # noqa: E402  (already loaded, silently)

__all__ = ["p"]
