"""`piflog verify`: the stop rule on one set's labelled trials — certified, refuted, or how many
more trials a decision needs."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from piflog.model import ActionParams

from .common import (
    check_probabilities,
    confidence_option,
    console,
    parse_params,
    plural,
    target_option,
    warn,
)

if TYPE_CHECKING:
    from piflog.analysis.verify import Verdict

DEFAULT_TARGET = 0.9
DEFAULT_CONFIDENCE = 0.95


def bound_text(lower: float, upper: float, digits: int) -> tuple[str, str]:
    """The two ends as printed: the lower rounded down, the upper up, so that a printed bound
    never claims more than the bound does (0.4996 against a target 0.5 is not "at least
    0.500"). The 1e-9 absorbs float noise (0.68 stored as 0.68000000000001)."""
    scale = 10**digits
    low = math.floor(lower * scale + 1e-9) / scale
    up = math.ceil(upper * scale - 1e-9) / scale
    return f"{low:.{digits}f}", f"{up:.{digits}f}"


def command(
    paths: Annotated[
        list[str],
        typer.Argument(
            help="Recordings: .mcap files, folders (every .mcap below) or globs.",
            metavar="RECORDINGS",
            show_default=False,
        ),
    ],
    params: Annotated[
        ActionParams,
        typer.Option(
            "--set",
            parser=parse_params,
            metavar="x=MM,phi=DEG",
            help="The parameter set to verify, e.g. x=3.5,phi=5.",
            show_default=False,
        ),
    ],
    target: Annotated[
        float,
        target_option(
            "The success probability to certify (0 < P < 1). Default: 0.9.",
        ),
    ] = DEFAULT_TARGET,
    confidence: Annotated[
        float,
        confidence_option(
            "Confidence of each end of the bound (0 < C < 1). Default: 0.95.",
        ),
    ] = DEFAULT_CONFIDENCE,
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print one JSON document (for scripts) instead: the table's numbers (the "
            "bounds unrounded) and the sentence under it.",
        ),
    ] = False,
) -> None:
    """Say whether one parameter set reaches a target success probability: certified,
    refuted, or how many more trials a decision needs.

    Reads the set's trials from the recordings in the order they were made: a real trial
    counts as a success when its latest label d is 2..5, a simulated trial by the simulator's
    verdict (one kind at a time). A real trial at the set without a label is an error that
    names the `piflog label` command giving it one.

    The bound is anytime-valid (a confidence sequence): it holds after every trial at once, so
    it may be looked at after each label and the trials stopped as soon as it decides, which a
    fixed-sample interval checked that often does not allow. certified: the lower end reaches
    the target; refuted: the upper end is below it; else continue, with about how many more
    trials at the set's current rate a decision needs. Each end holds at --confidence; a
    decision is wrong at most 1 - confidence of the time, however often it was checked. With
    the default target 0.9 at 95 %, a set succeeding 99 % of the time is certified after a
    median of 35 trials, one at 97 % after 60, and one at 70 % refuted after 20
    (docs/parts/robot.md).
    """
    # loaded here: every command's module is imported for `piflog --help`
    from piflog.analysis.verify import BOUND, set_outcomes, verify_sequence
    from piflog.recording import open_dataset

    check_probabilities(target, confidence)
    ds = open_dataset(paths)
    table = ds.trials()
    warn(ds.warnings)
    verdict = verify_sequence(set_outcomes(table, params), target, confidence)
    if as_json:
        document = {
            "set": {"x_mm": params.x_mm, "phi_deg": params.phi_deg},
            "trials": verdict.trials,
            "successes": verdict.successes,
            "success_rate": verdict.successes / verdict.trials,
            "lower_bound": verdict.lower_bound,
            "upper_bound": verdict.upper_bound,
            "target": target,
            "confidence": confidence,
            "bound": BOUND,
            "decision": verdict.decision,
            "decided_after": verdict.decided_after,
            "more_trials": verdict.more_trials,
            "meaning": meaning(params, verdict),
        }
        console.print_json(json.dumps(document))
        return
    table_out = Table(title=f"verify {params}")
    for name in ("trials", "successes", "rate", "at least", "at most", "target", "decision"):
        table_out.add_column(escape(name), justify="right")
    lower, upper = bound_text(verdict.lower_bound, verdict.upper_bound, 3)
    table_out.add_row(
        str(verdict.trials),
        str(verdict.successes),
        f"{verdict.successes / verdict.trials:.3f}",
        lower,
        upper,
        f"{target:g}",
        verdict.decision,
    )
    console.print(table_out)
    console.print(meaning(params, verdict), markup=False, soft_wrap=True)


def meaning(params: ActionParams, verdict: Verdict) -> str:
    """One plain sentence: what the bound says about the set, and what to do next."""
    level = f"{verdict.confidence * 100:g} %"
    lower, upper = bound_text(verdict.lower_bound, verdict.upper_bound, 3)
    target = f"{verdict.target:g}"
    n = verdict.trials
    after = (
        ""
        if verdict.decided_after is None
        else f" (decided after {verdict.decided_after} of its {plural(n, 'trial')})"
    )
    if verdict.decision == "certified":
        return (
            f"The success probability of {params} is at least {lower} at "
            f"{level}, however often it was checked: certified against the target "
            f"{target}{after}."
        )
    if verdict.decision == "refuted":
        return (
            f"The success probability of {params} is at most {upper} at "
            f"{level}, however often it was checked: below the target {target}, refuted{after}."
        )
    more = (
        f"about {plural(verdict.more_trials, 'more trial')} decide it if it goes on as so far"
        if verdict.more_trials is not None
        else "if it goes on as so far, no decision is in sight: it is close to the target"
    )
    return (
        f"The success probability of {params} is at least {lower} and at most "
        f"{upper}, each at {level}, however often it was checked: not "
        f"yet decided against the target {target} after {plural(n, 'trial')}; {more}."
    )
