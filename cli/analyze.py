"""`piflog analyze`: maps, KDEs, the best set, sim-vs-real agreement, crate displacement."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from .common import console, err_console, progress, spawn_option, spawn_viewer, warn

if TYPE_CHECKING:
    from piflog.analysis.run import Analysis


def command(
    paths: Annotated[
        list[str],
        typer.Argument(
            help="Recordings: .mcap files, folders (every .mcap below) or globs; sim and real "
            "sessions may be mixed.",
            show_default=False,
        ),
    ],
    outdir: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--outdir",
            help="Output folder (default: DIR/analysis/ for a folder, NAME.analysis/ beside a "
            "file). An earlier analysis there is replaced as a whole, only after success.",
            show_default=False,
        ),
    ] = None,
    spawn: Annotated[bool, spawn_option("Open the Rerun viewer on the result.")] = False,
    grid_size: Annotated[
        int,
        typer.Option(
            "--grid-size",
            help="Fine KDE grid per axis (rounded up to a power of 2).",
            min=16,
            max=2048,
        ),
    ] = 256,
    no_displacement: Annotated[
        bool, typer.Option("--no-displacement", help="Skip reading the marker-M3 poses.")
    ] = False,
    no_lattice_fallback: Annotated[
        bool,
        typer.Option(
            "--no-lattice-fallback",
            help="Keep a KDE that resolves single cells (a spike on each tested set) instead "
            "of redoing it with N = the number of distinct sets.",
        ),
    ] = False,
) -> None:
    """Rebuild the paper's maps from logs and show them in Rerun.

    From the simulated trials: successes per cell with a 95 % Clopper-Pearson
    interval, mean max bottle-crate force per cell (150 N limit flagged), the
    success map and the force-score map (q = clip(1 - F/150 N, 0, 1)) as
    kernel regressions (smoothed values over smoothed trials, diffusion
    bandwidths: right for any design, the paper's KDEs up to a constant on
    its uniform one), their product (the decision) and normalised sum, the
    best set (the product's maximum on the fine grid, inside the tested range)
    and further peaks. From labelled real trials: the KDE of the
    labels d, per-set statistics, the robot's successes per set (and blind
    / not) beside the simulator's cell there, both with 95 % Clopper-Pearson
    intervals and '!' where they do not overlap, and the Spearman agreement
    with the simulated product (all, blind, not blind). On a `piflog learn`
    folder: learn's certificate beside this analysis's estimate at the same
    set, and why the two may differ. From marker M3: crate
    translation and rotation per trial, peaks and contact spikes. From real
    trials with a measured wrench: per-set peak-force statistics, the
    measured force map beside the simulated one, their Spearman agreement
    per set, and M3 displacement against the measured force per trial.

    Writes analysis.rrd (with its layout), summary.json, trials.parquet,
    cells.parquet (per cell), displacement.parquet (per trial),
    displacement_sets.parquet (per set), forces_sets.parquet and
    forces_trials.parquet (measured forces) and PNG images of the maps into
    OUTDIR.
    """
    # imported here, not at start-up: every other piflog command loads this module too
    import scipy.stats  # noqa: F401 - the start-up of this command, not part of its work time

    from piflog.analysis.run import analyze
    from piflog.outputs.analysis import (
        check_outdir,
        default_outdir,
        earlier_inputs,
        find_learn_result,
        learn_beside_analysis,
        write_outputs,
    )
    from piflog.recording.reader import open_dataset

    start = time.perf_counter()
    dataset = open_dataset(paths)
    warn(dataset.warnings)
    printed = len(dataset.warnings)
    target = outdir if outdir is not None else default_outdir(list(paths))
    check_outdir(target)  # before the work: refuse a folder that is not an earlier analysis
    table = dataset.trials()
    # the bar only on a terminal: a transient bar still leaves an empty line in a pipe
    bar = progress(transient=True) if err_console.is_terminal else None
    with bar if bar is not None else contextlib.nullcontext():
        task = (
            bar.add_task("reading marker poses", total=max(table.height, 1), rate="")
            if bar is not None
            else None
        )

        def on_file(file: str, trials: int) -> None:
            if bar is not None and task is not None:
                bar.advance(task, trials)

        result = analyze(
            dataset,
            grid_size=grid_size,
            displacement=not no_displacement,
            lattice_fallback=not no_lattice_fallback,
            table=table,
            on_file=on_file,
        )
    warn(dataset.warnings[printed:])  # damage met while reading the marker poses
    warn(result.fallbacks)
    warn(result.warnings)
    warn([h for h in (widen_hint(result), retest_hint(result)) if h])
    learn_file, problems = find_learn_result(result.inputs)
    learn = None
    if learn_file is not None:
        learn, more = learn_beside_analysis(result, learn_file)
        problems += more
    warn(problems)
    replaced = earlier_inputs(target, result.inputs)
    files = write_outputs(result, target, learn=learn)
    if replaced is not None:
        warn(
            [
                f"{target}: replaced the earlier analysis there, made from other inputs "
                f"({_files_text(replaced)}; now {_files_text(result.inputs)}); "
                "give -o OUTDIR to keep both"
            ]
        )
    _print_peaks(result)
    _print_sim_vs_robot(result)
    _print_learn(result, learn)
    console.print(
        f"wrote {target}/ ({', '.join(sorted(p.name for p in files.values()))}) "
        f"in {time.perf_counter() - start:.1f} s",
        markup=False,
        soft_wrap=True,
    )
    if spawn:
        spawn_viewer(files["rrd"])


def _files_text(paths: list[str]) -> str:
    """A list of input files in a few words: all names up to three, else a count."""
    names = sorted(Path(p).name for p in paths)
    if len(names) <= 3:
        return ", ".join(names)
    return f"{len(names)} files: {', '.join(names[:2])}, ..."


def widen_hint(result: Analysis) -> str | None:
    """How to test beyond the edge the best set lies on: a --grid spec that extends that side
    by a quarter of the tested span (at least 4 steps), None when the best is inside."""
    best = result.best
    if best is None or not best.on_boundary or result.tested is None:
        return None
    axes = []
    for name, (lo, hi), value, step in zip(
        ("x", "phi"), result.tested, (best.x_mm, best.phi_deg), result.box.steps, strict=True
    ):
        step = step if step != float("inf") else 1.0
        grow = max(4, round((hi - lo) / 4 / step)) * step
        edge = step / 2
        lo2 = lo - grow if value - lo < edge else lo
        hi2 = hi + grow if hi - value < edge else hi
        axes.append(f"{name}={lo2:g}:{hi2:g}:{step:g}")
    return (
        "to test beyond that edge, widen the grid (--grid x=START:STOP:STEP,phi=START:STOP:STEP), "
        f"e.g. piflog record sim --grid {','.join(axes)}"
    )


def retest_hint(result: Analysis) -> str | None:
    """How to tell the two best peaks apart when the trials do not: re-test the nearest cells
    of both with more repetitions, or let ``piflog learn`` spend the trials; None otherwise."""
    if result.undecided is None:  # there is one only with two peaks
        return None
    cells = [p.cell for p in result.peaks[:2]]
    xs = "|".join(f"{v:g}" for v in sorted({c["x_mm"] for c in cells}))
    phis = "|".join(f"{v:g}" for v in sorted({c["phi_deg"] for c in cells}))
    return (
        "to tell them apart, re-test both with more repetitions and analyze the recordings "
        f"together, e.g. piflog record sim --grid 'x={xs},phi={phis}' --reps 100 -o DIR, or "
        "let piflog learn spend the trials where the decision is made"
    )


def _print_peaks(result: Analysis) -> None:
    from piflog.analysis.agreement import correlation_text
    from piflog.analysis.maps import counts_text

    if not result.peaks:
        console.print("no best set: no simulated trial succeeded (or none was given)")
        return
    table = Table(title="best set and peaks of the combined (product) map")
    columns = ("rank", "x [mm]", "phi [°]", "value", "cell", "wins", "95 % CI", "F [N]")
    for name in columns:
        table.add_column(escape(name), justify="right", no_wrap=True)
    for p in result.peaks:
        cell = p.cell
        force = cell["mean_force_n"]
        table.add_row(
            str(p.rank) + (" (edge)" if p.on_boundary else ""),
            f"{p.x_mm:.2f}",
            f"{p.phi_deg:.2f}",
            f"{p.value:.3f}",
            escape(f"[{cell['x_mm']:g}, {cell['phi_deg']:g}]"),
            f"{cell['successes']}/{cell['trials']}",
            f"{cell['lower_bound']:.2f}-{cell['upper_bound']:.2f}",
            "-" if force is None else f"{force:.0f}",
        )
    console.print(table)
    best = result.peaks[0].cell
    console.print(
        f"best set's nearest cell [{best['x_mm']:g}, {best['phi_deg']:g}]: {counts_text(best)}"
        ", from the cell's own trials. F: mean max contact force. Every cell: cells.parquet",
        markup=False,
        soft_wrap=True,
    )
    if result.real is not None and result.real.agreement:
        entry = result.real.agreement["all"]
        console.print(
            f"sim vs real (product map vs mean d per set): Spearman {correlation_text(entry)}",
            markup=False,
            soft_wrap=True,
        )
    _print_forces(result)


def _print_forces(result: Analysis) -> None:
    """The measured forces in two lines: agreement per set, displacement against force."""
    from piflog.analysis.agreement import correlation_text

    forces = result.forces
    if forces is None:
        return

    agreement = None if forces.agreement is None else forces.agreement["all"]
    displacement = None if forces.displacement is None else forces.displacement["translation"]
    console.print(
        f"measured forces: {forces.trials.height} real trials in {forces.sets.height} sets; "
        f"measured vs simulated force per set: Spearman {correlation_text(agreement)}; M3 "
        f"displacement vs measured force: Spearman {correlation_text(displacement, 'trials')}",
        markup=False,
        soft_wrap=True,
    )


def _print_sim_vs_robot(result: Analysis) -> None:
    """The robot's counts beside the simulator's per real set, ``!`` where the two 95 %
    intervals do not overlap (the one-character mark keeps the table within 80 columns), and
    one line naming those sets."""
    from piflog.viz.analysis import disagreement_text

    if result.real is None:
        return
    rows = list(result.real.beside_sim.iter_rows(named=True))
    table = Table(title="simulator and robot per set (95 % Clopper-Pearson intervals)")
    for name in ("x [mm]", "phi [°]", "blind", "robot", "robot CI", "sim cell", "sim CI", ""):
        table.add_column(escape(name), justify="right", no_wrap=True)
    nearby = False
    for row in rows:
        has_sim = row["sim_trials"] is not None
        own = bool(row["at_cell"])
        nearby = nearby or (has_sim and not own)
        table.add_row(
            f"{row['x_mm']:g}",
            f"{row['phi_deg']:g}",
            "yes" if row["blind"] else "no",
            f"{row['successes']}/{row['trials']}",
            f"{row['lower_bound']:.2f}-{row['upper_bound']:.2f}",
            f"{row['sim_successes']}/{row['sim_trials']}{'' if own else '*'}" if has_sim else "-",
            f"{row['sim_lower']:.2f}-{row['sim_upper']:.2f}" if has_sim else "-",
            "!" if row["disagree"] else "",
        )
    console.print(table)
    if nearby:
        console.print(
            "*: the set is no simulated cell; the nearest tested cell's counts (the warnings "
            "name it)",
            markup=False,
            soft_wrap=True,
        )
    differ = [row for row in rows if row["disagree"]]
    if differ:
        console.print(
            f"! {disagreement_text(differ)}; the simulator does not predict the robot there",
            markup=False,
            soft_wrap=True,
        )


def _print_learn(result: Analysis, learn: dict[str, Any] | None) -> None:
    """learn's certificate beside this analysis's estimate, and why the two may differ."""
    from piflog.analysis.run import peak_dict
    from piflog.viz.analysis import learn_lines

    if learn is None:
        return
    best = None if result.best is None else peak_dict(result.best)
    console.print("learn's certificate beside this analysis:", markup=False)
    for line in learn_lines(learn, best):
        console.print(f"  {line}", markup=False, soft_wrap=True)
    console.print(f"  why they may differ: {learn['note']}", markup=False, soft_wrap=True)
