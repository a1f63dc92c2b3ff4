"""piflog: data logging and replay analysis for robot Peg-in-Hole experiments.

The library is plain functions and dataclasses over numpy arrays and polars frames. It never
prints and never exits; see :mod:`piflog.errors` for what it raises.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("piflog")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
