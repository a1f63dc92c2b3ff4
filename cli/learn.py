"""`piflog learn`: the paper's incremental learning on the simulator, with a certified answer."""

from __future__ import annotations

import contextlib
import json
import math
import secrets
import shlex
import signal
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
    check_probabilities,
    check_run_options,
    confidence_option,
    console,
    err_console,
    grid_option,
    interrupted,
    live_view,
    new_run_folder,
    out_option,
    plural,
    progress,
    scene_option,
    seed_option,
    target_option,
    warn,
    workers_option,
)
from .verify import bound_text

if TYPE_CHECKING:
    from piflog.learn.learner import Learner
    from piflog.learn.rounds import Round
    from piflog.learn.run import LearnSession, LearnSummary
    from piflog.sim.runner import RunStart
    from piflog.viz.live import LiveLearn

#: The default budget on the paper's grid: 731 trials for 585 sets, 1.25 a set (docs/parts/
#: learn.md: the pick within 0.05 of the best in 238 of 240 runs on the default simulator).
PAPER_SETS = 585
DEFAULT_BUDGET = 731
#: ... and no fewer than this many rounds of trials (a round is 16): the initial design, a few
#: rounds to explore and the fresh trials to verify.
MIN_ROUNDS = 4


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
        target_option(
            "Stop once the chosen set's certified lower bound reaches this success "
            "probability (0 < P < 1), or once verification refutes it for this target and "
            "its runner-up. Default: none (verify to the end of the budget).",
        ),
    ] = None,
    confidence: Annotated[
        float | None,
        confidence_option(
            "Confidence of each certified bound (one-sided). Default: 0.95.",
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
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print one JSON document (for scripts) instead of the table: learn.json's "
            "content with what the table and its lines say (certified, trials run now and "
            "recorded before, the budget it would take).",
        ),
    ] = False,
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
    decision on /piflog/learn/round, the result in DIR/learn.json. The table says whether
    --target was met; a pick whose certified bound is 0 (a budget too small for the grid) is
    no best set, and the line under it says what budget it would take. Ctrl-C stops cleanly,
    keeping every trial run (those of the round in progress too); --resume continues.
    """
    from piflog.learn.run import run_learning

    check_run_options(workers, backend)
    if budget is not None and budget < 1:
        raise InputError(f"--budget {budget}: expected a whole number of trials >= 1")
    check_probabilities(target, confidence)
    parsed_grid = Grid.parse(grid) if grid is not None else None
    scene_config = SceneConfig.load(scene) if scene is not None else None
    session, out = _session(
        out, parsed_grid, seed, scene_config, budget, target, confidence, resume=resume
    )

    out_of_range = session.scene.geometry.grid_out_of_range(session.grid)
    warn([out_of_range] if out_of_range else [])

    def open_live(spawn: bool, url: str | None) -> LiveLearn:
        from piflog.viz.live import LiveLearn

        return LiveLearn(session.grid, spawn=spawn, connect=url)

    bar = progress(unit="trials")
    task = bar.add_task("learn", total=session.config.budget, rate="")
    said = err_console if as_json else console  # with --json, stdout holds the document only

    def on_start(learner: Learner, start: RunStart) -> None:
        bar.update(task, completed=start.recorded, rate=_leader_text(learner))
        if start.recorded:
            said.print(
                f"resuming {out}: {plural(start.recorded, 'trial')} recorded "
                f"({_rounds_text(learner.trials_used, learner.rounds, start.recorded)})",
                markup=False,
                soft_wrap=True,
            )

    def on_trial(_row: dict[str, Any]) -> None:
        bar.advance(task)

    def on_round(plan: Round, learner: Learner) -> None:
        bar.update(task, rate=_leader_text(learner))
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
    if as_json:
        console.print_json(json.dumps(_document(summary, session.grid), allow_nan=False))
    if summary.stopped_by is not None and not out.exists():
        raise interrupted(summary.stopped_by, "stopped before the first trial: nothing recorded")
    if summary.stopped_by is not None:
        command_line = f"piflog learn --resume -o {shlex.quote(str(out))}"
        raise interrupted(summary.stopped_by, f"{_kept_text(summary)}; resume with: {command_line}")
    if not as_json:
        _print_result(summary, len(session.grid))


def _session(
    out: Path | None,
    grid: Grid | None,
    seed: int | None,
    scene: SceneConfig | None,
    budget: int | None,
    target: float | None,
    confidence: float | None,
    *,
    resume: bool,
) -> tuple[LearnSession, Path]:
    """The learning session the options ask for and its folder: the one in -o DIR resumed
    (options given must match it), else a new one."""
    from piflog.learn.config import LearnConfig
    from piflog.learn.run import LearnSession, ResumeMismatchError, resume_session

    if resume:
        if out is None:
            raise InputError("--resume needs -o DIR: the learning folder to continue")
        try:
            session = resume_session(
                out,
                grid=grid,
                seed=seed,
                scene=scene,
                budget=budget,
                target=target,
                confidence=confidence,
            )
        except ResumeMismatchError as exc:
            raise InputError(f"--{exc.name} {exc}; leave it out to resume") from None
    else:
        defaults = LearnConfig()
        session = LearnSession.new(
            grid or Grid.paper(),
            seed=secrets.randbelow(2**31) if seed is None else seed,
            config=LearnConfig(
                budget=defaults.budget if budget is None else budget,
                target=target,
                confidence=defaults.confidence if confidence is None else confidence,
            ),
            scene=scene or SceneConfig(),
        )
        default_out = Path("recordings") / time.strftime("learn-%Y%m%dT%H%M%SZ", time.gmtime())
        out = new_run_folder(out, default_out, "continues")
    return session, out


def _leader_text(learner: Learner) -> str:
    """The progress bar's words for where the learner stands."""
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


def _rounds_text(told: int, rounds: int, kept: int) -> str:
    """``46 in 3 complete rounds, 5 of the round in progress``: how the kept trials split."""
    text = f"{told} in {plural(rounds, 'complete round')}"
    if kept > told:
        text += f", {kept - told} of the round in progress"
    return text


def _kept_text(summary: LearnSummary) -> str:
    """What an interrupted run kept, the numbers adding up to what a resume reports."""
    result = summary.result
    budget = int(result["config"]["budget"])
    kept = summary.kept
    split = _rounds_text(result["trials_used"], result["rounds"], kept)
    return (
        f"{plural(kept, 'trial')} kept ({split}; {summary.already_done} recorded before, "
        f"{summary.ran} run now), every shard closed; the budget of {budget} leaves at most "
        f"{max(0, budget - kept)} to run"
    )


def _certified(best: dict[str, Any] | None) -> bool:
    """A pick is certified when its lower bound, as printed (rounded down), is above 0."""
    return best is not None and float(bound_text(best["lower_bound"], 1.0, 3)[0]) > 0


def suggested_budget(sets: int, round_size: int = 16) -> int:
    """The budget this grid would take: the default's 1.25 trials a set (731 on the paper's
    585), and no fewer than :data:`MIN_ROUNDS` rounds."""
    return max(math.ceil(DEFAULT_BUDGET * sets / PAPER_SETS), MIN_ROUNDS * round_size)


def _too_small(result: dict[str, Any], sets: int) -> int | None:
    """The budget it would take, when nothing is certified and the budget is below it."""
    if _certified(result["best"]):
        return None
    wanted = suggested_budget(sets, int(result["config"].get("round_size", 16)))
    return wanted if int(result["config"]["budget"]) < wanted else None


def _target_text(result: dict[str, Any]) -> str | None:
    """``target 0.9 met`` / ``not met`` / ``not decided`` (None without a target)."""
    target = result.get("target")
    if target is None:
        return None
    verdict = {True: "met", False: "not met", None: "not decided"}[result.get("target_met")]
    return f"target {target:g} {verdict}"


def _document(summary: LearnSummary, grid: Grid) -> dict[str, Any]:
    """--json: learn.json's content and what the table and its lines add."""
    result = summary.result
    finished = summary.stopped_by is None and summary.finished
    return {
        **result,
        "certified": _certified(result["best"]),
        "target_text": _target_text(result),
        "sets": len(grid),
        "sets_tried": summary.sets_tried,
        "suggested_budget": _too_small(result, len(grid)) if finished else None,
        "trials_kept": summary.kept,
        "trials_in_round": summary.in_round,
        "recorded_before": summary.already_done,
        "ran": summary.ran,
        "elapsed_s": summary.elapsed_s,
        "workers": summary.workers,
        "interrupted": signal.Signals(summary.stopped_by).name if summary.stopped_by else None,
        "learn_json": str(summary.out_dir / "learn.json") if finished else None,
        "meaning": _said(summary, len(grid)) if finished else None,
    }


def _said(summary: LearnSummary, sets: int) -> str:
    """The sentence under the table: what the certificate says, or why there is none."""
    if _certified(summary.result["best"]):
        return _meaning(summary.result)
    return _not_certified(summary.result, sets, summary.sets_tried)


def _print_result(summary: LearnSummary, sets: int) -> None:
    result = summary.result
    best = result["best"]
    verified = best is not None and "selection" in best
    certified = _certified(best)
    target = _target_text(result)
    title = "learn: the best set" if certified else "learn: no set certified, the pick so far"
    table = Table(title=title + (f" ({target})" if target else ""))
    # successes/trials in one column each: the table fits 80 columns (a log, a narrow terminal)
    columns = ["x [mm]", "phi [°]", "trials", "rate", "certified", "force [N]"]
    if verified:
        columns[2:3] = ["fresh", "explored"]
    for name in columns:
        table.add_column(escape(name), justify="right", no_wrap=True)
    if best is not None:
        force = best["mean_force_n"]
        rate = best["success_rate"]
        lower, upper = bound_text(best["lower_bound"], best["upper_bound"], 3)
        cells = [
            f"{best['x_mm']:g}",
            f"{best['phi_deg']:g}",
            f"{best['successes']}/{best['trials']}",
            "-" if rate is None else f"{rate:.3f}",
            escape(f"[{lower}, {upper}]"),
            "-" if force is None else f"{force:.0f}",
        ]
        if verified:
            chosen = best["selection"]
            cells.insert(3, f"{chosen['successes']}/{chosen['trials']}")
        table.add_row(*cells)
    console.print(table)
    for step in result.get("refuted") or []:
        moved_on = best is not None and (best["x_mm"], best["phi_deg"]) != (
            step["x_mm"],
            step["phi_deg"],
        )
        console.print(
            f"refuted: x={step['x_mm']:g},phi={step['phi_deg']:g} "
            f"{step['successes']}/{step['trials']} fresh trials, at most "
            f"{bound_text(0.0, step['upper_bound'], 3)[1]}, below "
            + ("the target" if step["against"] == "target" else "the runner-up's estimate")
            + ("; the rest of the budget went to the runner-up" if moved_on else ""),
            markup=False,
            soft_wrap=True,
        )
    console.print(_said(summary, sets), markup=False, soft_wrap=True)
    before = f"{summary.already_done} recorded before, " if summary.already_done else ""
    console.print(
        f"{plural(result['trials_used'], 'trial')} in {plural(result['rounds'], 'round')} "
        f"({before}{summary.ran} run now, {summary.elapsed_s:.1f} s), stopped: "
        f"{result['stopped']}" + (f", {target}" if target else "") + f"; the bound: "
        f"{result['bound']}; seed {result['seed']} -> {summary.out_dir / 'learn.json'}",
        markup=False,
        soft_wrap=True,
    )


def _not_certified(result: dict[str, Any], sets: int, tried: int) -> str:
    """Why no set is certified, and what it would take."""
    best = result["best"]
    budget = int(result["config"]["budget"])
    if best is None:
        said = f"No set is certified: the run stopped before a set was chosen ({budget} trials)."
    else:
        where = f"x={best['x_mm']:g},phi={best['phi_deg']:g}"
        counts = f"{best['successes']}/{best['trials']}"
        if "selection" in best:
            chosen = best["selection"]
            counts += f" in its fresh trials ({chosen['successes']}/{chosen['trials']} exploring)"
        said = (
            f"No set is certified: the pick so far, {where}, went {counts}, so its certified "
            "lower bound is 0: it is no best set."
        )
    wanted = _too_small(result, sets)
    if wanted is not None:
        said += (
            f" The budget, {plural(budget, 'trial')}, is too small for {plural(sets, 'set')} "
            f"({tried} tried): the default, {DEFAULT_BUDGET} trials for the paper's "
            f"{PAPER_SETS} sets, came within 0.05 of the best set in 238 of 240 runs on the "
            f"default simulator; at that 1.25 trials a set (and at least {MIN_ROUNDS} rounds) "
            f"this grid takes --budget {wanted}."
        )
    else:
        said += (
            f" The budget ({budget} trials, {tried} of {plural(sets, 'set')} tried) was not "
            "what fell short: no set tried succeeded often enough, so the scene may allow "
            "little success on this grid (piflog record sim --grid ... shows where it does)."
        )
    return said


def _meaning(result: dict[str, Any]) -> str:
    """What the certificate says, in words."""
    best = result["best"]
    where = f"x={best['x_mm']:g},phi={best['phi_deg']:g}"
    level = f"{result['confidence'] * 100:g} %"
    lower = bound_text(best["lower_bound"], best["upper_bound"], 3)[0]
    said = (
        f"The success probability of {where} is at least {lower}, at "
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
