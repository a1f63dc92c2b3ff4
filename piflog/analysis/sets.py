"""The parameter sets of a trial table: the trials at a set, and the tested sets nearest to
one (what a message names when no trial is at the set asked for)."""

from __future__ import annotations

import polars as pl

from piflog.model import ActionParams

#: Two sets closer than this (mm, deg) are the same set (the table's floats are parsed text).
SAME_SET = 1e-6


def at_set(params: ActionParams) -> pl.Expr:
    """The trial table's rows at ``params`` (each value within :data:`SAME_SET`)."""
    return ((pl.col("x_mm") - params.x_mm).abs() < SAME_SET) & (
        (pl.col("phi_deg") - params.phi_deg).abs() < SAME_SET
    )


def nearest_sets(table: pl.DataFrame, params: ActionParams, count: int = 3) -> list[ActionParams]:
    """The ``count`` tested parameter sets of ``table`` nearest to ``params`` (mm and degrees
    weighed alike; a tie by x, then phi)."""
    cells = table.select("x_mm", "phi_deg").unique()
    dist = (cells["x_mm"] - params.x_mm) ** 2 + (cells["phi_deg"] - params.phi_deg) ** 2
    ordered = cells.with_columns(dist=dist).sort("dist", "x_mm", "phi_deg").head(count)
    return [ActionParams(x, phi) for x, phi in ordered.select("x_mm", "phi_deg").iter_rows()]
