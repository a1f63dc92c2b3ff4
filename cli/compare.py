"""`piflog compare A B`: two runs side by side, per set and map by map."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from piflog.errors import InputError

from .common import console, plural, print_written, spawn_option, spawn_viewer, warn

#: At most this many sets go into the terminal's table (those that disagree first); every set
#: is in compare.json and sets.parquet.
MAX_ROWS = 20


def command(
    a: Annotated[
        str,
        typer.Argument(
            help="Run A: a folder (a sweep's or a learn run's shards), an .mcap file or a glob.",
            metavar="A",
            show_default=False,
        ),
    ],
    b: Annotated[
        str,
        typer.Argument(help="Run B: any of the kinds A may be.", metavar="B", show_default=False),
    ],
    outdir: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--outdir",
            help="Output folder (default: A-vs-B/ beside A). An earlier comparison there is "
            "replaced as a whole, only after success.",
            show_default=False,
        ),
    ] = None,
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print the numbers of the table (runs, scenes, every set, the maps' "
            "differences) as one JSON document on stdout instead of the table.",
        ),
    ] = False,
    auto_scale: Annotated[
        bool,
        typer.Option(
            "--auto-scale",
            help="Colour the maps over both runs' joint range instead of the fixed scales "
            "(A and B share one scale either way).",
        ),
    ] = False,
    grid_size: Annotated[
        int,
        typer.Option(
            "--grid-size",
            help="Fine grid per axis of each run's maps and of the common one.",
            min=16,
            max=2048,
        ),
    ] = 256,
    spawn: Annotated[bool, spawn_option("Open the Rerun viewer on the result.")] = False,
) -> None:
    """Set two runs side by side: sweeps, learn folders or real sessions.

    Each run is analysed alone, as piflog analyze would. Per set that
    either run tested: both runs' successes / trials with exact 95 %
    Clopper-Pearson intervals, the difference, and where they disagree (the
    intervals do not overlap; Fisher's exact test, not adjusted for many
    sets). Where both runs have simulated maps: the success, force-score
    and product maps of A and B on one colour scale, and their difference
    B - A. Runs of one tested x or phi: their curves together. The scenes:
    the same, or which values differ.

    Writes compare.json, sets.parquet (every set), compare.rrd (with its
    layout) and PNGs (A | B | B - A per map) into OUTDIR.
    """
    import scipy.stats  # noqa: F401 - the start-up of this command, not part of its work time

    from piflog.analysis.compare import compare, run_kind
    from piflog.analysis.run import analyze
    from piflog.analysis.session_groups import ScenesDiffer
    from piflog.outputs.analysis import run_name
    from piflog.outputs.compare import (
        check_compare_outdir,
        default_compare_outdir,
        write_comparison,
    )
    from piflog.recording.dataset import open_dataset

    start = time.perf_counter()
    seen: set[str] = set()
    names = (run_name([a]), run_name([b]))
    if names[0] == names[1]:
        names = (f"A {names[0]}", f"B {names[1]}")
    datasets = []
    for label, path in (("A", a), ("B", b)):
        try:
            dataset = open_dataset([path])
        except InputError as exc:
            raise InputError(f"run {label}: {exc}") from None
        warn(dataset.warnings, seen)
        datasets.append(dataset)
    if set(datasets[0].files) == set(datasets[1].files):
        raise InputError(f"{a}, {b}: A and B are the same recordings (expected two runs)")
    target = outdir if outdir is not None else default_compare_outdir(a, b)
    check_compare_outdir(target)  # before the work
    results = []
    for label, name, dataset in zip(("A", "B"), names, datasets, strict=True):
        try:
            result = analyze(dataset, grid_size=grid_size, displacement=False)
            run_kind(result, f"run {label} ({name})")  # one kind per run, before any warning
            results.append(result)
        except ScenesDiffer as exc:
            raise InputError(
                f"run {label} ({name}): {exc}; compare takes one scene per run: give each "
                "scene's recordings as A or B"
            ) from None
        except InputError as exc:
            text = str(exc)
            raise InputError(
                text if text.startswith("run ") else f"run {label} ({name}): {text}"
            ) from None
    from piflog.analysis.agreement import NO_SIMULATION_NOTE

    for result in results:  # a real run is analysed alone on purpose: no note that says so
        warn([w for w in result.warnings if w != NO_SIMULATION_NOTE], seen)
    comparison = compare(results[0], results[1], names, grid_size=grid_size)
    files, data = write_comparison(comparison, target, auto_scale=auto_scale)
    if as_json:
        report = {"outdir": str(target), "files": sorted(p.name for p in files.values()), **data}
        sys.stdout.write(json.dumps(report, indent=2, allow_nan=False) + "\n")
    else:
        _print(data, names)
        print_written(target, files, start)
    if spawn:
        spawn_viewer(files["rrd"])


def _run_line(label: str, run: dict[str, Any]) -> str:
    kinds = sorted({s["kind"] for s in run["sessions"]})
    design = run["design"]["sim"] or run["design"]["real"]
    spans = ""
    if design is not None:
        sets = plural(design["sets"], "tested set")
        spans = f", {sets}" if design["kind"] == "sets" else f", a {design['kind']} of {sets}"
    return (
        f"{label}: {run['name']} ({'/'.join(kinds)}, {plural(len(run['sessions']), 'session')}, "
        f"{plural(run['trials'], 'trial')}{spans})"
    )


def _print(data: dict[str, Any], names: tuple[str, str]) -> None:
    from piflog.viz.summary_text import agreement_text, scenes_text

    console.print(_run_line("A", data["a"]), markup=False, soft_wrap=True)
    console.print(_run_line("B", data["b"]), markup=False, soft_wrap=True)
    console.print(scenes_text(data["scenes"]), markup=False, soft_wrap=True)
    rows = [r for r in data["sets"] if r["a_trials"] is not None and r["b_trials"] is not None]
    shown = sorted(rows, key=lambda r: (not r["disjoint"], r["p_value"]))[:MAX_ROWS]
    shown.sort(key=lambda r: (r["x_mm"], r["phi_deg"]))
    if shown:
        title = "per set tested by both (exact 95 % CI)"
        if len(rows) > len(shown):
            title = f"per set: the {len(shown)} of {len(rows)} that differ most (exact 95 % CI)"
        table = Table(title=title)
        for name in ("x", "phi", "A", "A CI", "B", "B CI", "B - A", "p", ""):
            table.add_column(escape(name), justify="right", no_wrap=True)
        for r in shown:
            table.add_row(
                f"{r['x_mm']:g}",
                f"{r['phi_deg']:g}",
                f"{r['a_successes']}/{r['a_trials']}",
                f"{r['a_lower']:.2f}-{r['a_upper']:.2f}",
                f"{r['b_successes']}/{r['b_trials']}",
                f"{r['b_lower']:.2f}-{r['b_upper']:.2f}",
                f"{r['difference']:+.2f}",
                f"{r['p_value']:.2g}",
                "!" if r["disjoint"] else "",
            )
        console.print(table)
        console.print(
            f"x [mm], phi [deg]; A: {names[0]}, B: {names[1]}: successes / trials; p: Fisher's "
            "exact test; !: the intervals do not overlap. Every set: sets.parquet",
            markup=False,
            soft_wrap=True,
        )
    agreement = data["agreement"]
    only = [
        f"{plural(agreement[key], 'set')} only in {name}"
        for key, name in (("only_a", names[0]), ("only_b", names[1]))
        if agreement[key]
    ]
    console.print(
        agreement_text(data) + (f"; {', '.join(only)}" if only else ""),
        markup=False,
        soft_wrap=True,
    )
    for name, d in data["maps"]["difference"].items():
        if d["mean"] is None:
            continue
        big = d["largest"]
        console.print(
            f"{name.replace('_', '-')} map B - A: mean {d['mean']:+.3f}, from {d['min']:+.3f} "
            f"to {d['max']:+.3f}, largest at [{big['x_mm']:.1f} mm, {big['phi_deg']:.1f} deg]",
            markup=False,
            soft_wrap=True,
        )
    for note in data["notes"]:
        console.print(note, markup=False, soft_wrap=True)
