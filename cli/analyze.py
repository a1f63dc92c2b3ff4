"""`piflog analyze`: maps, KDEs, the best set, sim-vs-real agreement, crate displacement."""

from __future__ import annotations

import contextlib
import json
import shlex
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from piflog.errors import InputError

from .common import (
    console,
    err_console,
    plural,
    print_written,
    progress,
    spawn_option,
    spawn_viewer,
    warn,
)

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
    pool: Annotated[
        bool,
        typer.Option(
            "--pool",
            help="Pool simulated recordings of different scenes into one map (refused "
            "without it; piflog compare A B sets two runs side by side instead).",
        ),
    ] = False,
    auto_scale: Annotated[
        bool,
        typer.Option(
            "--auto-scale",
            help="Colour each map over its own range instead of the fixed scales (success "
            "0-1, force 0-150 N, combined 0-1) that make images comparable.",
        ),
    ] = False,
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print the numbers of the tables (sessions, best set and peaks, per-set "
            "counts, real sets) as one JSON document on stdout instead of the tables.",
        ),
    ] = False,
    verbose: Annotated[
        bool,
        typer.Option(
            "-v", "--verbose", help="Also print how each map's bandwidth was chosen (details)."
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

    Sets that span no map get their own counts instead: one or two tested
    sets (a re-test) their successes with exact 95 % intervals, one tested x
    or phi the success curve along the other axis. Simulated recordings of
    different scenes are refused unless --pool (piflog compare sets two runs
    side by side).

    Writes analysis.rrd (with its layout), summary.json, trials.parquet,
    cells.parquet (per cell), displacement.parquet (per trial),
    displacement_sets.parquet (per set), forces_sets.parquet and
    forces_trials.parquet (measured forces) and PNG images of the maps into
    OUTDIR.
    """
    # imported here, not at start-up: every other piflog command loads this module too
    import scipy.stats  # noqa: F401 - the start-up of this command, not part of its work time

    from piflog.analysis.run import analyze
    from piflog.analysis.session_groups import ScenesDiffer
    from piflog.analysis.summary import summary
    from piflog.outputs.analysis import (
        check_outdir,
        default_outdir,
        earlier_inputs,
        find_learn_result,
        learn_beside_analysis,
        run_name,
        write_outputs,
    )
    from piflog.recording.dataset import open_dataset

    start = time.perf_counter()
    seen: set[str] = set()  # each warning once, however many parts report it
    dataset = open_dataset(paths)
    warn(dataset.warnings, seen)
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

        try:
            result = analyze(
                dataset,
                grid_size=grid_size,
                displacement=not no_displacement,
                lattice_fallback=not no_lattice_fallback,
                table=table,
                on_file=on_file,
                pool=pool,
            )
        except ScenesDiffer as exc:
            raise InputError(f"{exc}; {SCENES_HINT}") from None
    warn(dataset.warnings, seen)  # damage met while reading the marker poses
    warn(result.warnings, seen)
    if verbose:
        warn(result.fallbacks, seen, kind="detail")
    warn([h for h in (widen_hint(result), retest_hint(result)) if h], seen)
    learn_file, problems = find_learn_result(result.inputs)
    learn = None
    if learn_file is not None:
        learn, more = learn_beside_analysis(result, learn_file)
        problems += more
    warn(problems, seen)
    replaced = earlier_inputs(target, result.inputs)
    files = write_outputs(
        result, target, learn=learn, name=run_name(list(paths)), auto_scale=auto_scale
    )
    if replaced is not None:
        warn(
            [
                f"{target}: replaced the earlier analysis there, made from other inputs "
                f"({_files_text(replaced)}; now {_files_text(result.inputs)}); "
                "give -o OUTDIR to keep both"
            ],
            seen,
        )
    if as_json:
        data = json_report(summary(result, learn=learn), target, files)
        sys.stdout.write(json.dumps(data, indent=2, allow_nan=False) + "\n")
    else:
        for note in result.notes:
            console.print(note, markup=False, soft_wrap=True)
        _print_sets(result)
        _print_peaks(result)
        _print_sim_vs_robot(result)
        _print_learn(result, learn)
        print_written(target, files, start)
    if spawn:
        spawn_viewer(files["rrd"])


#: What the command adds to the library's refusal of different scenes: the options.
SCENES_HINT = (
    "analyze each scene's recordings alone, or give --pool to pool them anyway, or set two "
    "runs side by side with piflog compare A B"
)

#: The keys of summary.json that ``--json`` prints (the numbers of the tables), with
#: ``outdir`` and ``files``.
JSON_KEYS = (
    "inputs",
    "sessions",
    "pooled",
    "design",
    "notes",
    "best",
    "peaks",
    "undecided",
    "sets",
    "real",
    "agreement",
    "learn",
    "counts",
    "warnings",
)


def json_report(data: dict[str, Any], outdir: Path, files: dict[str, Path]) -> dict[str, Any]:
    """``--json``: the table's numbers from summary.json, where they were written, and the
    files."""
    return {
        "outdir": str(outdir),
        "files": sorted(p.name for p in files.values()),
        **{key: data[key] for key in JSON_KEYS},
    }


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
    of both with more repetitions, or (unless the trials are a learn run's already) let
    ``piflog learn`` spend the trials; None otherwise."""
    if result.undecided is None:  # there is one only with two peaks
        return None
    cells = [p.cell for p in result.peaks[:2]]
    xs = "|".join(f"{v:g}" for v in sorted({c["x_mm"] for c in cells}))
    phis = "|".join(f"{v:g}" for v in sorted({c["phi_deg"] for c in cells}))
    hint = (
        "to tell them apart, re-test both with more repetitions and analyze the recordings "
        f"together, e.g. piflog record sim --grid 'x={xs},phi={phis}' --reps 100 -o DIR"
    )
    if any(s.kind == "learn" for s in result.sessions):  # learn spent these trials already
        return hint
    return f"{hint}, or let piflog learn spend the trials where the decision is made"


def _print_sets(result: Analysis) -> None:
    """A design without maps: each tested simulated set's own counts (a line's in order along
    it), with the exact interval and the mean force."""
    if result.sim is not None or result.cells is None:
        return
    sim_design = result.design.get("sim")
    from piflog.analysis.design import tested_sets

    rows = tested_sets(result.cells, None if sim_design is None else sim_design.axis)
    table = Table(title="simulated trials per set (exact 95 % CI)")
    for name in ("x [mm]", "phi [°]", "wins", "rate", "95 % CI", "F [N]"):
        table.add_column(escape(name), justify="right", no_wrap=True)
    for c in rows:
        force = c["mean_force_n"]
        table.add_row(
            f"{c['x_mm']:g}",
            f"{c['phi_deg']:g}",
            f"{c['successes']}/{c['trials']}",
            f"{c['success_rate']:.2f}",
            f"{c['lower_bound']:.2f}-{c['upper_bound']:.2f}",
            "-" if force is None else f"{force:.0f}",
        )
    console.print(table)
    console.print(
        "F: mean max contact force. The intervals are each set's own (not adjusted for "
        "comparing several)",
        markup=False,
        soft_wrap=True,
    )


def _print_peaks(result: Analysis) -> None:
    from piflog.analysis.agreement import correlation_text
    from piflog.analysis.maps import counts_text

    if result.sim is None:  # no maps: the per-set counts (_print_sets) or real trials alone
        if result.cells is not None and not result.peaks:
            console.print("no simulated trial succeeded")
        _print_forces(result)
        return
    if not result.peaks:
        console.print("no best set: no simulated trial succeeded")
        _print_forces(result)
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
    agreement = None if result.real is None or not result.real.agreement else result.real.agreement
    entry = None if agreement is None else agreement["all"]
    # a correlation of fewer than 3 sets says nothing: the per-set table says it all
    if entry is not None and entry["n_sets"] >= 3:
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
    """The real trials per set: the robot's counts, interval and mean label d, beside the
    simulator's (when there are simulated trials), ``!`` where the two 95 % intervals do not
    overlap (the one-character mark keeps the table within 80 columns), and one line naming
    those sets."""
    from piflog.viz.summary_text import disagreement_text

    if result.real is None:
        return
    rows = list(result.real.beside_sim.iter_rows(named=True))
    with_sim = result.cells is not None
    trials = sum(int(r["trials"]) for r in rows)
    title = (
        "simulator and robot per set" if with_sim else "real trials per set"
    ) + " (95 % Clopper-Pearson intervals)"
    table = Table(title=title)
    names = ["x", "phi", "blind", "robot", "robot CI", "mean d"]
    names += ["sim", "sim CI", ""] if with_sim else []
    for name in names:
        table.add_column(escape(name), justify="right", no_wrap=True)
    nearby = False
    for row in rows:
        has_sim = row["sim_trials"] is not None
        own = bool(row["at_cell"])
        nearby = nearby or (has_sim and not own)
        cells = [
            f"{row['x_mm']:g}",
            f"{row['phi_deg']:g}",
            "yes" if row["blind"] else "no",
            f"{row['successes']}/{row['trials']}",
            f"{row['lower_bound']:.2f}-{row['upper_bound']:.2f}",
            "-" if row["mean_d"] is None else f"{row['mean_d']:.1f}",
        ]
        if with_sim:
            cells += [
                f"{row['sim_successes']}/{row['sim_trials']}{'' if own else '*'}"
                if has_sim
                else "-",
                f"{row['sim_lower']:.2f}-{row['sim_upper']:.2f}" if has_sim else "-",
                "!" if row["disagree"] else "",
            ]
        table.add_row(*cells)
    console.print(table)
    console.print(
        f"x [mm], phi [deg]; robot: successes (d 2..5) / labelled trials, "
        f"{plural(trials, 'trial')} in {plural(len(rows), 'set')}; mean d: of the labels (0 "
        "fell, 1 failure, 2..5 success)"
        + ("; sim: the simulated cell's successes / trials" if with_sim else ""),
        markup=False,
        soft_wrap=True,
    )
    if nearby:
        console.print(
            "*: the set is no simulated cell; the nearest tested cell's counts (the warnings "
            "name it)",
            markup=False,
            soft_wrap=True,
        )
    differ = [row for row in rows if row["disagree"]]
    if differ:
        real_paths = sorted({shlex.quote(f) for f in result.real_trials["file"].to_list()})
        console.print(
            f"! {disagreement_text(differ)}; the simulator does not predict the robot there "
            f"(`piflog fit {' '.join(real_paths)}` fits the simulator's scene to the robot's "
            f"labels)",
            markup=False,
            soft_wrap=True,
        )


def _print_learn(result: Analysis, learn: dict[str, Any] | None) -> None:
    """learn's certificate beside this analysis's estimate, and why the two may differ."""
    from piflog.analysis.summary import peak_dict
    from piflog.viz.summary_text import learn_lines

    if learn is None:
        return
    best = None if result.best is None else peak_dict(result.best)
    console.print("learn's certificate beside this analysis:", markup=False)
    for line in learn_lines(learn, best):
        console.print(f"  {line}", markup=False, soft_wrap=True)
    console.print(f"  why they may differ: {learn['note']}", markup=False, soft_wrap=True)
