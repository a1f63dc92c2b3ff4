"""`piflog fit`: fit the simulator's scene to the robot's labelled trials."""

from __future__ import annotations

import datetime as dt
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from piflog.errors import InputError

from .common import console, output_option, plural, scene_option, seed_option, warn, workers_option

if TYPE_CHECKING:
    from piflog.fit.run import SceneFit


def parse_params(text: str) -> tuple[tuple[str, ...], dict[str, tuple[float, float]]]:
    """``KEY[=LOW:HIGH],...``: the keys, and the search ranges given."""
    keys, ranges = [], {}
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        key, _, span = item.partition("=")
        keys.append(key)
        if span:
            low, _, high = span.partition(":")
            try:
                ranges[key] = (float(low), float(high))
            except ValueError:
                raise InputError(
                    f"--params {item}: expected KEY=LOW:HIGH with numbers, e.g. "
                    f"geometry.hole_clearance_mm=1.0:2.6"
                ) from None
    return tuple(keys), ranges


def command(
    paths: Annotated[
        list[str],
        typer.Argument(
            help="The robot's recordings (record real, import rosbag), or a simulated "
            "stand-in's: .mcap files, folders or globs.",
            show_default=False,
        ),
    ],
    output: Annotated[
        Path | None,
        output_option(
            "Write the fitted scene here (a scene file, each fitted value commented with its "
            "interval and its recordings); never overwritten. Default: report only."
        ),
    ] = None,
    scene: Annotated[
        Path | None,
        scene_option("The base scene to start from (a scene file). Default: the built-in one."),
    ] = None,
    params: Annotated[
        str | None,
        typer.Option(
            "--params",
            help="The scene keys to fit, comma-separated; a key that is not a noise sigma may "
            "carry its search range, KEY=LOW:HIGH (default: its base value +- 50 %). "
            "Default: the four noise sigmas.",
            show_default=False,
        ),
    ] = None,
    pivot: Annotated[
        str | None,
        typer.Option(
            "--pivot",
            help="The crate noise's pivot: hole, crate, or both (each simulated, the likelier "
            "kept). Default: the base scene's.",
            show_default=False,
        ),
    ] = None,
    sim_trials: Annotated[
        int | None,
        typer.Option(
            "--sim-trials",
            help="Simulated trials over all sets, grid points and pivots (the cost: about "
            "40 trials/s on 2 cores). Default: 6000.",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[int, seed_option("Seed of the simulated batch. Default: 0.")] = 0,
    workers: Annotated[int | None, workers_option("Worker processes. Default: every core.")] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON document (for scripts) instead.")
    ] = False,
) -> None:
    """Fit the simulator to what the robot shows: the scene values under which the robot's
    labelled trials are likeliest, each with its 95 % interval.

    A real trial counts as a success when its latest label d is 2..5 (unlabelled ones are left
    out); a simulated stand-in's by the simulator's verdict. At every set the robot tried, the
    simulator runs one batch of trials with its noise drawn wide; each candidate noise sigma
    reweights that batch (importance sampling on the same draws), so the likelihood is smooth
    and one batch serves them all. Keys that are not sigmas are simulated on a grid of their
    values, with the same draws. A key whose interval reaches its search range's edge is not
    identified by the labels: it is reported with its interval, and the fitted scene keeps its
    base value, unless that interval leaves the base out and the likelihood-ratio test rejects
    the base scene (bounded on one side: the fitted value is taken, the base would contradict
    the labels). The likelihood-ratio test says whether the base scene is rejected.

    The lab's loop (docs/parts/robot.md): learn in simulation, plan, record real, fit, learn
    again on the fitted scene (`--scene FITTED.yaml`), verify at the robot.
    """
    # loaded here: every command's module is imported for `piflog --help`
    from piflog.fit.likelihood import NOISE_KEYS
    from piflog.fit.run import SIM_TRIALS, FitSettings, fit_scene, observed_counts, summary
    from piflog.recording import open_dataset
    from piflog.scene import SceneConfig

    if output is not None and output.exists():
        raise InputError(f"{output}: already exists; piflog never overwrites a scene file")
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected an integer >= 1")
    keys, ranges = parse_params(params) if params is not None else (NOISE_KEYS, {})
    base = SceneConfig.load(scene) if scene is not None else SceneConfig()
    settings = FitSettings(
        keys=keys,
        ranges=ranges,
        pivot=pivot,
        sim_trials=SIM_TRIALS if sim_trials is None else sim_trials,
        seed=seed,
    )
    ds = open_dataset(paths)
    observed = observed_counts(ds.trials(), ", ".join(paths))
    warn(ds.warnings)
    from .common import progress_counter

    with progress_counter("fit: simulating", unit="trials") as on_progress:
        fitted = fit_scene(
            observed,
            base,
            settings,
            workers=workers or os.cpu_count() or 1,
            progress=on_progress,
        )
    if output is not None:
        header, comments = fitted_comments(fitted, paths, scene)
        fitted.scene.write(output, header=header, comments=comments)
    if as_json:
        document = summary(fitted, paths)
        document["output"] = None if output is None else str(output)
        console.print_json(json.dumps(document))
        return
    report(fitted)
    if output is not None:
        console.print(
            f"wrote the fitted scene to {output}; use it with --scene {output}", markup=False
        )


def _value(v: float) -> str:
    return f"{v:.3g}"


def report(fitted: SceneFit) -> None:
    """The keys, the likelihoods and the per-set table."""
    result = fitted.result
    obs = fitted.observed
    title = f"fit: {plural(int(obs.trials.sum()), 'labelled trial')} at {plural(obs.sets, 'set')}"
    keys = Table(title=title)
    for name in ("key", "base", "fitted", "95 % interval", "identified"):
        keys.add_column(escape(name), justify="left" if name == "key" else "right", no_wrap=True)
    for k in result.keys:
        # an end at the search range's edge is censored there: the labels allow farther
        lower = ("<=" if k.lower <= k.low_edge else "") + _value(k.lower)
        upper = (">=" if k.upper >= k.high_edge else "") + _value(k.upper)
        keys.add_row(
            k.key,
            _value(k.start),
            _value(k.fitted) if k.changed else f"{_value(k.start)} (kept)",
            f"{lower} - {upper}",
            "yes" if k.identified else ("bounded" if k.changed else "no"),
        )
    console.print(keys)
    for k in result.keys:
        if k.identified:
            continue
        reach = (
            f"95 % interval {_value(k.lower)}-{_value(k.upper)} reaches the search range "
            f"{_value(k.low_edge)}-{_value(k.high_edge)}"
        )
        said = (
            f"{k.key}: bounded on one side only ({reach}), but the interval leaves the base "
            f"{_value(k.start)} out: the fitted scene takes {_value(k.fitted)}"
            if k.changed
            else f"{k.key}: not identified by these labels ({reach}); the fitted scene keeps "
            f"the base value {_value(k.start)}"
        )
        console.print(said, markup=False, soft_wrap=True)
    if len(fitted.fits) > 1:
        pivots = ", ".join(
            f"{f.pivot}: log-likelihood {f.result.loglik_max:.2f}" for f in fitted.fits
        )
        console.print(f"crate pivot {fitted.pivot} kept ({pivots})", markup=False)
    verdict = "rejected" if result.p_value < 0.05 else "not rejected"
    console.print(
        f"log-likelihood: base scene {result.loglik_base:.2f}, fitted {result.loglik_fitted:.2f} "
        f"(maximum {result.loglik_max:.2f}); the base scene is {verdict} at 5 % "
        f"(likelihood-ratio p = {result.p_value:.3g}, {plural(len(result.keys), 'key')})",
        markup=False,
        soft_wrap=True,
    )
    sets = Table(title="per set: the robot, the base scene, the fitted scene (95 % intervals)")
    for name in ("x [mm]", "phi [°]", "robot", "base", "fitted"):
        sets.add_column(escape(name), justify="right")
    for s in result.sets:
        sets.add_row(
            f"{s.x_mm:g}",
            f"{s.phi_deg:g}",
            f"{s.successes}/{s.trials} ({s.robot_lower:.2f}-{s.robot_upper:.2f})",
            f"{s.base:.2f} ({s.base_lower:.2f}-{s.base_upper:.2f})",
            f"{s.fitted:.2f} ({s.fitted_lower:.2f}-{s.fitted_upper:.2f})",
        )
    console.print(sets)


def fitted_comments(
    fitted: SceneFit, paths: list[str], scene: Path | None
) -> tuple[list[str], dict[str, str]]:
    """The fitted scene file's header and its comments on the fitted keys."""
    result = fitted.result
    sources = ", ".join(paths)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d")
    comments = {}
    for k in result.keys:
        interval = f"95 % interval {_value(k.lower)}-{_value(k.upper)}"
        if k.identified:
            comments[k.key] = f"fitted ({interval}; base {_value(k.start)}) to {sources}"
        elif k.changed:
            comments[k.key] = (
                f"fitted, bounded on one side ({interval}, the search range's edge; base "
                f"{_value(k.start)} left out) to {sources}"
            )
        else:
            comments[k.key] = f"not identified ({interval}, the search range's edge): base kept"
    if len(fitted.fits) > 1:
        comments["noise.crate_pivot"] = "fitted: the likelier of hole and crate"
    obs = fitted.observed
    header = [
        f"piflog fit {when}: {scene or 'the built-in scene'} fitted to "
        f"{plural(int(obs.trials.sum()), 'labelled trial')} at {plural(obs.sets, 'set')} of "
        f"{sources}",
        f"log-likelihood {result.loglik_base:.2f} (base) -> {result.loglik_fitted:.2f}; "
        f"likelihood-ratio p = {result.p_value:.3g}",
        "",
    ]
    return header, comments
