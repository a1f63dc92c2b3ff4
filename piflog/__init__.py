"""piflog: data logging and replay analysis for robot Peg-in-Hole experiments.

The library is plain functions and dataclasses over numpy arrays and polars frames. It never
prints and never exits; see :mod:`piflog.errors` for what it raises.
"""

from __future__ import annotations

import functools

__all__ = ["__version__"]


@functools.cache
def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("piflog")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "0.0.0+unknown"


def __getattr__(name: str) -> str:
    # looked up when first asked for: importlib.metadata costs a command's start 60 ms
    if name == "__version__":
        return _version()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
