"""`piflog path` (being built: see the open issues)."""

from __future__ import annotations

import typer


def command() -> None:
    """Not built yet."""
    raise typer.Exit(3)
