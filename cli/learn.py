"""`piflog learn`: the paper's incremental learning on the simulator, with a certified answer."""

from __future__ import annotations

import contextlib
import secrets
import shlex
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from piflog.errors import InputError
from piflog.model import Grid
from piflog.scene import SceneConfig

from .common import (
    ConnectOption,
    RerunOption,
    backend_option,
    check_run_options,
    console,
    grid_option,
    interrupted,
    live_view,
    new_run_folder,
    out_option,
    plural,
    progress,
    scene_option,
    seed_option,
    warn,
    workers_option,
)

if TYPE_CHECKING:
    from piflog.learn.learner import Learner, Round
    from piflog.viz.live import LiveLearn


def command(
    out: Annotated[
        Path | None,
        out_option(
            "Output folder: the trials' shards, the round records, learn.json. Default: "
            "recordings/learn-<UTC timestamp>/. An existing folder is refused unless --resume."
        ),
    ] = None,
    grid: Annotated[
        str | None,
        grid_option(
            "paper (13 x 45 cells), coarse (7 x 12) or a SPEC like "
            "'x=-30:30:5,phi=-44:44:2' (mm, deg): the sets to choose among. Default: paper."
        ),
    ] = None,
    budget: Annotated[
        int | None,
        typer.Option(
            "--budget",
            help=(
                "Trials at most. Default: 731, a quarter of the paper's 2925. On the default "
                "simulator the pick came within 0.05 of the best set in 238 of 240 runs at 731 "
                "(docs/parts/learn.md)."
            ),
            show_default=False,
        ),
    ] = None,
    target: Annotated[
        float | None,
        typer.Option(
            "--target",
            help="Stop once the chosen set's certified lower bound reaches this success "
            "probability (0 < P < 1), or once verification refutes it for this target and "
            "its runner-up. Default: none (verify to the end of the budget).",
            show_default=False,
        ),
    ] = None,
    confidence: Annotated[
        float | None,
        typer.Option(
            "--confidence",
            help="Confidence of each certified bound (one-sided). Default: 0.95.",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int | None,
        seed_option(
            "Session seed: every decision and each trial's noise derive from it. "
            "Default: a random one (printed and recorded)."
        ),
    ] = None,
    scene: Annotated[
        Path | None,
        scene_option("A scene file (`piflog scene -o FILE`). Default: the built-in scene."),
    ] = None,
    workers: Annotated[
        int | None,
        workers_option(
            "Worker processes (Ray actors with --backend ray). Default: every core. The "
            "decisions do not depend on it."
        ),
    ] = None,
    backend: Annotated[str, backend_option("worker processes")] = "local",
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Continue the run in -o DIR (after a crash or Ctrl-C) with the decisions an "
            "uninterrupted run would have made; its settings come from DIR.",
        ),
    ] = False,
    rerun: RerunOption = False,
    connect: ConnectOption = None,
) -> None:
    """Find the best parameter set with a fraction of the grid's trials, and say how sure.

    The paper's "incremental statistical learning": a first round tries a sub-grid once each,
    then each round of 16 trials goes where the decision is made (top-two Thompson sampling on
    a kernel-pooled posterior: the cells that may be best, and their strongest rivals); the
    last 30 % of the budget races the leader's region against the best rival region far from
    it, where the choice that costs success is made. The decision reads each trial's pose
    perturbation as a control variate: a count is corrected for how kind its trials' drawn
    noise was (a logistic model of success given the set and the noise), which takes out
    about half of its variance at the default simulator's best sets; the certificate stays on
    the raw counts. Among
    sets tied in success (within 0.02, each with at least 3/4 of the leader's own trials) the
    lower contact force wins.

    Select, then verify: exploring ends when 70 % of --budget is spent (earlier once no rival
    can beat the leader; later, up to 75 %, while the best rival region far from the leader
    still has a 5 % chance of beating it); the leader is the pick, and the rest of the budget
    runs fresh trials at the pick only. The certificate comes from those fresh trials alone:
    the choice was made before them, so it needs no split over the cells. It is an
    anytime-valid bound (a one-sided beta-mixture confidence sequence, its prior centred on
    the exploring estimate), so the run may stop on --target at any round and a resume is
    exact. If the fresh trials refute the pick (its upper bound below the best far rival's
    lower estimate, or below --target), learn says so and spends what is left on that
    runner-up.

    Every trial is recorded as a sweep's (analyze and view read DIR as usual), each round's
    decision on /piflog/learn/round, the result in DIR/learn.json. Ctrl-C stops cleanly;
    --resume continues.
    """
    from piflog.learn.learner import LearnConfig
    from piflog.learn.run import LearnSession, ResumeMismatchError, resume_session, run_learning

    check_run_options(workers, backend)
    if budget is not None and budget < 1:
        raise InputError(f"--budget {budget}: expected a whole number of trials >= 1")
    if target is not None and not 0 < target < 1:
        raise InputError(f"--target {target:g}: expected a success probability, 0 < P < 1")
    if confidence is not None and not 0 < confidence < 1:
        raise InputError(f"--confidence {confidence:g}: expected a probability, 0 < C < 1")
    parsed_grid = Grid.parse(grid) if grid is not None else None
    scene_config = SceneConfig.load(scene) if scene is not None else None
    if resume:
        if out is None:
            raise InputError("--resume needs -o DIR: the learning folder to continue")
        try:
            session = resume_session(
                out,
                grid=parsed_grid,
                seed=seed,
                scene=scene_config,
                budget=budget,
                target=target,
                confidence=confidence,
            )
        except ResumeMismatchError as exc:
            raise InputError(f"--{exc.name} {exc}; leave it out to resume") from None
    else:
        defaults = LearnConfig()
        session = LearnSession.new(
            parsed_grid or Grid.paper(),
            seed=secrets.randbelow(2**31) if seed is None else seed,
            config=LearnConfig(
                budget=defaults.budget if budget is None else budget,
                target=target,
                confidence=defaults.confidence if confidence is None else confidence,
            ),
            scene=scene_config or SceneConfig(),
        )
        default_out = Path("recordings") / time.strftime("learn-%Y%m%dT%H%M%SZ", time.gmtime())
        out = new_run_folder(out, default_out, "continues")

    def open_live(spawn: bool, url: str | None) -> LiveLearn:
        from piflog.viz.live import LiveLearn

        return LiveLearn(session.grid, spawn=spawn, connect=url)

    bar = progress()
    task = bar.add_task("learn", total=session.config.budget, rate="")

    def leader_text(learner: Learner) -> str:
        record = learner.records[-1] if learner.records else None
        lead = record["leader"] if record is not None else None
        checked = record.get("verification") if record is not None else None
        if checked is not None:
            return (
                f"verifying x={checked['x_mm']:g},phi={checked['phi_deg']:g} "
                f"{checked['successes']}/{checked['trials']}, at least "
                f"{checked['lower_bound']:.3f}"
            )
        if lead is None:
            return "initial design"
        return (
            f"leader x={lead['x_mm']:g},phi={lead['phi_deg']:g} "
            f"{lead['successes']}/{lead['trials']}, certified >= {lead['lower_bound']:.2f}"
        )

    def on_start(learner: Learner) -> None:
        bar.update(task, completed=learner.trials_used, rate=leader_text(learner))
        if learner.trials_used:
            console.print(
                f"resuming {out}: {plural(learner.trials_used, 'trial')} recorded, "
                f"{plural(learner.rounds, 'round')} complete",
                markup=False,
            )

    def on_trial(_row: dict[str, Any]) -> None:
        bar.advance(task)

    def on_round(plan: Round, learner: Learner) -> None:
        bar.update(task, rate=leader_text(learner))
        if live is not None:
            live.round_done(learner.records[-1], learner.posterior().mean)

    with contextlib.ExitStack() as stack:
        live = live_view(stack, rerun, connect, open_live, "learning")
        with bar:
            summary = run_learning(
                session,
                out,
                workers=workers,
                resume=resume,
                backend=backend,
                on_start=on_start,
                on_trial=on_trial,
                on_round=on_round,
            )
    if live is not None:
        warn(live.warnings)
    if summary.stopped_by is not None:
        command_line = f"piflog learn --resume -o {shlex.quote(str(out))}"
        raise interrupted(
            summary.stopped_by,
            f"{plural(summary.result['trials_used'], 'trial')} kept, every shard closed; "
            f"resume with: {command_line}",
        )
    _print_result(summary.result, out, summary.elapsed_s, summary.ran)


def _print_result(result: dict[str, Any], out: Path, elapsed_s: float, ran: int) -> None:
    best = result["best"]
    verified = best is not None and "selection" in best
    table = Table(title=f"learn: the best set (stopped: {result['stopped']})")
    columns = ["x [mm]", "phi [deg]", "trials", "successes", "rate", "certified", "force [N]"]
    if verified:
        columns[2:4] = ["fresh trials", "successes"]
        columns.insert(4, "explored")
    for name in columns:
        table.add_column(escape(name), justify="right")
    if best is not None:
        force = best["mean_force_n"]
        rate = best["success_rate"]
        cells = [
            f"{best['x_mm']:g}",
            f"{best['phi_deg']:g}",
            str(best["trials"]),
            str(best["successes"]),
            "-" if rate is None else f"{rate:.3f}",
            escape(f"[{best['lower_bound']:.3f}, {best['upper_bound']:.3f}]"),
            "-" if force is None else f"{force:.0f}",
        ]
        if verified:
            chosen = best["selection"]
            cells.insert(4, f"{chosen['successes']}/{chosen['trials']}")
        table.add_row(*cells)
    console.print(table)
    for step in result.get("refuted") or []:
        console.print(
            f"refuted: x={step['x_mm']:g},phi={step['phi_deg']:g} "
            f"{step['successes']}/{step['trials']} fresh trials, at most "
            f"{step['upper_bound']:.3f}, below "
            + ("the target" if step["against"] == "target" else "the runner-up's estimate")
            + ("; the rest of the budget went to the runner-up" if best is not None else ""),
            markup=False,
            soft_wrap=True,
        )
    if best is not None:
        console.print(_meaning(result), markup=False, soft_wrap=True)
    console.print(
        f"{plural(result['trials_used'], 'trial')} in {plural(result['rounds'], 'round')} "
        f"({ran} run now, {elapsed_s:.1f} s), stopped: {result['stopped']}; the bound: "
        f"{result['bound']}; seed {result['seed']} -> {out / 'learn.json'}",
        markup=False,
        soft_wrap=True,
    )


def _meaning(result: dict[str, Any]) -> str:
    """What the certificate says, in words."""
    best = result["best"]
    where = f"x={best['x_mm']:g},phi={best['phi_deg']:g}"
    level = f"{result['confidence'] * 100:g} %"
    said = (
        f"The success probability of {where} is at least {best['lower_bound']:.3f}, at "
        f"{level}, however long the run went"
    )
    if "selection" in best:
        said += f" (from its {plural(best['trials'], 'fresh trial')} alone)"
    target, met = result.get("target"), result.get("target_met")
    if target is not None:
        said += {
            True: f"; the target {target:g} is met.",
            False: f"; the target {target:g} is not met"
            + (": its upper bound fell below it." if "selection" in best else "."),
            None: f"; the target {target:g} is not decided within the budget.",
        }[met]
    else:
        said += "."
    return said
