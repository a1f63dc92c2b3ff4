"""A trial's card: parameters, outcome, forces, displacement, perturbation and the label
history, as Markdown.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import polars as pl

from piflog.model import FORCE_LIMIT_N, OutcomeLabel
from piflog.viz.trial_data import TrialData


def _fmt(value: Any, unit: str = "", digits: int = 1) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def outcome_markdown(
    data: TrialData, row: Mapping[str, Any], labels: pl.DataFrame, file_name: str
) -> str:
    """The trial's card: parameters, outcome, forces, displacement, perturbation, labels."""
    s, o = data.start, data.outcome
    d = row.get("d")
    verdict = (
        "incomplete (no outcome)"
        if data.outcome is None
        else (
            "not labelled yet"
            if d is None
            else f"{'success' if OutcomeLabel(d).is_success else 'failure'}: d = {d}, "
            f"{OutcomeLabel(d).meaning}"
        )
    )
    lines = [
        f"## Trial {s.trial} of `{file_name}`",
        "",
        f"**x = {s.x_mm:g} mm, φ = {s.phi_deg:g}°, rep {s.rep}** — {verdict}",
        "",
        "| | |",
        "|---|---|",
        f"| key | `{s.key}` |",
        f"| seed | {_fmt(s.seed)} |",
        f"| blind | {s.blind} |",
        f"| recorded d | {_fmt(None if o is None else o.d)} |",
        *(
            [f"| suggested d (from the peak force) | {o.d_suggested} |"]
            if o is not None and o.d_suggested is not None
            else []
        ),
        f"| max contact force | {_fmt(None if o is None else o.max_contact_force_n, ' N')} "
        f"(limit {FORCE_LIMIT_N:g} N) |",
        f"| max hole force | {_fmt(None if o is None else o.max_hole_force_n, ' N')} |",
        f"| max crate force | {_fmt(None if o is None else o.max_crate_force_n, ' N')} |",
        f"| crate displacement | {_fmt(None if o is None else o.crate_disp_mm, ' mm', 2)} |",
        f"| crate rotation | {_fmt(None if o is None else o.crate_rot_deg, '°', 2)} |",
        f"| reason | {(None if o is None else o.reason) or '–'} |",
        f"| duration | {_fmt((data.end_ns() - s.start_ns) / 1e9, ' s', 2)} |",
        f"| frames | {len(data.image_blobs)} |",
    ]
    noise = s.perturbation
    if noise:
        lines += ["", "**Perturbation**", ""]
        for body, b in (("crate", noise.crate), ("bottle", noise.bottle)):
            lines.append(
                f"- {body}: {b.pos_mm:+.2f} mm along {b.pos_axis}, "
                f"{b.rot_deg:+.2f}° about {b.rot_axis}"
            )
    lines += ["", "**Label history**", ""]
    if labels.is_empty():
        lines.append("no labels given (the recorded outcome stands)")
    else:
        lines += ["| when (UTC) | d | note |", "|---|---|---|"]
        for lab in labels.iter_rows(named=True):
            when = np.datetime64(int(lab["labelled_ns"]), "ns").astype("datetime64[s]")
            lines.append(f"| {when} | {lab['d']} | {lab['note'] or ''} |")
        lines.append("")
        if row.get("source") == "sim":
            lines.append(
                "the simulator's verdict stays the trial's d and success; the latest label is "
                "shown beside it (label_d)"
            )
        else:
            lines.append("the latest label decides the trial's d and success")
    return "\n".join(lines)
