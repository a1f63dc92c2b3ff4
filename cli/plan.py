"""`piflog plan`: the robot's trials from a simulated result, as a plan file for record real."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from piflog.errors import InputError
from piflog.files import replacing

from .common import (
    check_probabilities,
    confidence_option,
    console,
    output_option,
    plural,
    seed_option,
    target_option,
    warn,
)

if TYPE_CHECKING:
    import polars as pl

    from piflog.analysis.plan import PlanSet, SimResult


def command(
    sources: Annotated[
        list[str],
        typer.Argument(
            help="An analysis folder (piflog analyze), a learn folder (piflog learn), or "
            "recordings: .mcap files, folders or globs (analysed as piflog analyze does).",
            show_default=False,
        ),
    ],
    output: Annotated[
        Path, output_option("The plan CSV to write; an existing one is kept unless --force.")
    ],
    sets: Annotated[
        int | None,
        typer.Option(
            "--sets",
            help="Sets in the plan: the best, the second peak, then contrast sets. Default: 10.",
            show_default=False,
        ),
    ] = None,
    trials: Annotated[
        int | None,
        typer.Option("--trials", help="Trials per set. Default: 10.", show_default=False),
    ] = None,
    seed: Annotated[
        int, seed_option("Seed of the run order (the sets do not depend on it). Default: 0.")
    ] = 0,
    verify: Annotated[
        bool,
        typer.Option(
            "--verify",
            help="Plan the best set alone, with the trials that certify it against --target "
            "in 9 of 10 sessions at the simulator's predicted rate.",
        ),
    ] = False,
    target: Annotated[
        float | None,
        target_option(
            "With --verify: the success probability to certify (0 < P < 1). Default: 0.9.",
        ),
    ] = None,
    confidence: Annotated[
        float | None,
        confidence_option(
            "With --verify: the certificate's confidence. Default: 0.95.",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an existing plan file at -o.")
    ] = False,
) -> None:
    """Choose the robot's trials from a simulated result (the paper's section 4.2).

    By default the paper's design: the best set, the second peak of the combined map, and
    contrast sets spread over the simulated map (on tested cells, not next to each other),
    half promising (a simulated success rate at least half the best tested cell's) and half
    not; 10 sets x 10 trials. For a learn folder the best set is learn.json's. The run order
    is shuffled in rounds (each set once per round), so that a drift at the robot falls on
    every set alike. The rule: docs/parts/robot.md.

    The plan file has one row per trial in run order (trials = 1): x_mm, phi_deg, trials,
    sim_success, sim_lower, sim_upper (the nearest tested cell's simulated success with its
    95 % Clopper-Pearson interval) and role (best, peak, promising, contrast). Record it with
    piflog record real --plan FILE (without --shuffle: the file is the order), and the paper's
    second series with --blind.
    """
    from piflog.analysis.plan import SETS, TRIALS, VERIFY_QUANTILE, choose_sets, run_order
    from piflog.analysis.plan import verify_set as verify_plan

    if output.exists() and not force:
        raise InputError(f"{output}: already exists; give --force to replace it")
    if not output.parent.is_dir():
        raise InputError(f"{output}: folder {output.parent} does not exist")
    if sets is not None and sets < 1:
        raise InputError(f"--sets {sets}: expected a number of sets >= 1")
    if trials is not None and trials < 1:
        raise InputError(f"--trials {trials}: expected a number of trials per set >= 1")
    check_probabilities(target, confidence)
    if verify and (sets is not None or trials is not None):
        raise InputError(
            "--verify plans the best set alone with the trials its certificate needs: "
            "leave out --sets and --trials"
        )
    if not verify and (target is not None or confidence is not None):
        raise InputError("--target and --confidence choose the trials of --verify: add it")

    goal = 0.9 if target is None else target
    level = 0.95 if confidence is None else confidence
    sim = _read_source(sources)
    if verify:
        chosen = [verify_plan(sim, goal, level, quantile=VERIFY_QUANTILE)]
    else:
        chosen = choose_sets(
            sim, SETS if sets is None else sets, TRIALS if trials is None else trials
        )
    if len(chosen) > 1 and all(s.role != "peak" for s in chosen):
        warn(["the combined map has no second peak: its set is a promising one instead"])
    rows = run_order(chosen, seed)
    _write_plan(rows, output)
    _print_plan(chosen, sim.tested)
    done = (
        f"certifies >= {goal:g} at {level:g} confidence in {VERIFY_QUANTILE:.0%} of sessions "
        "at the simulator's rate"
        if verify
        else f"run order shuffled with seed {seed}"
    )
    console.print(
        f"wrote {output}: {plural(rows.height, 'trial')} in {plural(len(chosen), 'set')} "
        f"({done}); record with: piflog record real --plan {output} ...",
        markup=False,
        soft_wrap=True,
    )


def _read_source(sources: list[str]) -> SimResult:
    """The simulated result of SOURCE: an analysis folder as written, a learn folder's trials
    analysed with learn.json's best set, or recordings analysed."""
    from piflog.analysis.plan import from_analysis, read_analysis_folder, with_best
    from piflog.analysis.run import analyze
    from piflog.analysis.session_groups import ScenesDiffer
    from piflog.learn.run import RESULT_FILE
    from piflog.recording.dataset import open_dataset

    folder = Path(sources[0])
    if len(sources) == 1 and (folder / "summary.json").is_file():
        return read_analysis_folder(folder)
    dataset = open_dataset(sources)
    warn(dataset.warnings)
    try:
        sim = from_analysis(analyze(dataset, displacement=False))
    except ScenesDiffer as exc:
        raise InputError(
            f"{exc}; plan from one scene's recordings, or pool them with piflog analyze --pool "
            f"and plan from its analysis folder"
        ) from None
    learned = folder / RESULT_FILE
    if len(sources) == 1 and learned.is_file():
        try:
            best = json.loads(learned.read_text("utf-8")).get("best")
        except (OSError, ValueError) as exc:
            raise InputError(f"{learned}: cannot read ({exc})") from None
        if not best:
            raise InputError(f"{learned}: no best set (the run stopped before it had a leader)")
        sim = with_best(sim, best["x_mm"], best["phi_deg"])
    return sim


def _write_plan(rows: pl.DataFrame, output: Path) -> None:
    """The plan CSV, put in place whole (a temporary file beside it, then renamed)."""
    import polars as pl

    with replacing(output) as tmp:
        rows.with_columns(pl.col("sim_success", "sim_lower", "sim_upper").round(4)).write_csv(tmp)


def _print_plan(chosen: list[PlanSet], tested: int) -> None:
    table = Table(title=f"plan: {plural(len(chosen), 'set')} from {tested} tested cells")
    for name in ("role", "x [mm]", "phi [°]", "trials", "sim success", "95 % CI", "cell"):
        table.add_column(escape(name), justify="left" if name == "role" else "right")
    for s in chosen:
        table.add_row(
            s.role,
            f"{s.x_mm:g}",
            f"{s.phi_deg:g}",
            str(s.trials),
            f"{s.sim_success:.2f}",
            f"{s.sim_lower:.2f}-{s.sim_upper:.2f}",
            f"{s.sim_successes}/{s.sim_trials}",
        )
    console.print(table)
