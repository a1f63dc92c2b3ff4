"""`piflog record sim`: the paper's Peg-in-Hole sweep in pybullet, every trial recorded."""

from __future__ import annotations

import contextlib
import secrets
import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from piflog.errors import InputError
from piflog.model import ActionParams, Grid, TrialOutcome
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
    from piflog.sim.run_config import SweepConfig
    from piflog.sim.sweep import SweepSummary
    from piflog.viz.live import LiveSweep


def command(
    out: Annotated[
        Path | None,
        out_option(
            "Output folder (one MCAP shard per worker). Default: "
            "recordings/sweep-<UTC timestamp>/. An existing folder is refused unless --resume."
        ),
    ] = None,
    scene: Annotated[
        Path | None,
        scene_option(
            "A scene file (YAML; `piflog scene -o FILE` writes the defaults): crate, "
            "bottle, drive, noise, markers, camera. Default: the built-in scene. Recorded "
            "with the session; a --resume runs the recorded scene."
        ),
    ] = None,
    grid: Annotated[
        str | None,
        grid_option(
            "paper (13 x 45 cells), coarse (7 x 12) or a SPEC like "
            "'x=-30:30:5,phi=-44:44:2', 'x=3.5,phi=5', 'x=-10|0|3.5,phi=-30:30:10' (mm, deg). "
            "Default: paper."
        ),
    ] = None,
    reps: Annotated[
        int | None,
        typer.Option(
            "--reps",
            help="Repetitions per cell, each with its own noise. Default: 5.",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int | None,
        seed_option(
            "Session seed; each trial's noise seed derives from it, the "
            "cell and the repetition. Default: a random one (printed and recorded)."
        ),
    ] = None,
    workers: Annotated[
        int | None,
        workers_option("Worker processes (with --backend ray: Ray actors). Default: every core."),
    ] = None,
    images: Annotated[
        bool,
        typer.Option(
            "--images", help="Render camera frames into the recording (slow: for small sweeps)."
        ),
    ] = False,
    fps: Annotated[
        float | None,
        typer.Option(
            "--fps",
            help="Frames per second of simulated time (needs --images). Default: 10.",
            show_default=False,
        ),
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Finish the sweep in -o DIR: run only the trials not yet "
            "complete there, into new shard files. Grid, reps, seed, noise and scene come "
            "from DIR.",
        ),
    ] = False,
    backend: Annotated[str, backend_option("process pool")] = "local",
    servo: Annotated[
        bool,
        typer.Option(
            "--servo",
            help="Visual servoing before each action: render, detect M1/M2, PBVS steps until "
            "converged (frames, detections and steps recorded; slow).",
        ),
    ] = False,
    blind: Annotated[
        bool,
        typer.Option("--blind", help="With --servo: no crate update from the final M2 reading."),
    ] = False,
    rerun: RerunOption = False,
    connect: ConnectOption = None,
) -> None:
    """Run the Peg-in-Hole sweep: every (x, phi) cell, --reps times under the paper's pose noise.

    Each trial is recorded (start with noise and planned path, phases, contact forces every
    physics step, ground-truth poses at 30 Hz, outcome) so that `piflog analyze DIR` rebuilds
    the maps from the files alone.

    Ctrl-C (or SIGTERM) stops cleanly: each worker finishes or drops the trial in hand and
    closes its shard, and the command prints how to resume (exit code 130, or 143 on SIGTERM).
    """
    # imported here: pybullet (which prints a banner) loads only for this command
    from piflog.sim.run_config import SweepConfig
    from piflog.sim.sweep import default_out_dir, run_sweep

    check_run_options(workers, backend)
    if reps is not None and reps < 1:
        raise InputError(f"--reps {reps}: expected an integer >= 1")
    if fps is not None and not images:
        raise InputError(f"--fps {fps:g} needs --images (it is the rate of the camera frames)")
    if fps is not None and fps <= 0:
        raise InputError(f"--fps {fps:g}: expected a number of frames per second > 0")
    rate = (10.0 if fps is None else fps) if images else None
    if blind and not servo:
        raise InputError("--blind needs --servo (it skips the servo's final crate update)")
    parsed_grid = Grid.parse(grid) if grid is not None else None
    scene_config = SceneConfig.load(scene) if scene is not None else None
    if resume:
        if out is None:
            raise InputError("--resume needs -o DIR: the sweep folder to finish")
        config = _resumed_config(out, scene_config, parsed_grid, reps, seed, rate)
    else:
        config = SweepConfig.new(
            parsed_grid or Grid.paper(),
            reps=5 if reps is None else reps,
            seed=secrets.randbelow(2**31) if seed is None else seed,
            scene=scene_config or SceneConfig(),
            image_rate_hz=rate or 0.0,
            servo=servo,
            blind=blind,
        )
        out = new_run_folder(out, default_out_dir(), "finishes")

    out_of_range = config.scene.geometry.grid_out_of_range(config.grid)
    warn([out_of_range] if out_of_range else [])

    def open_live(spawn: bool, url: str | None) -> LiveSweep:
        from piflog.viz.live import LiveSweep

        return LiveSweep(config.grid, spawn=spawn, connect=url)

    bar = progress(unit="trials")
    task = bar.add_task("sweep", total=None, rate="")
    state = {"done": 0}

    def on_start(to_run: int, already: int) -> None:
        bar.update(task, total=to_run)
        if already:
            console.print(
                f"resuming {out}: {plural(already, 'trial')} complete, {to_run} to run",
                markup=False,
            )

    def on_result(row: dict[str, Any]) -> None:
        state["done"] += 1
        elapsed = bar.tasks[task].elapsed or 0.0
        rate = f"{state['done'] / elapsed:.1f} trials/s" if elapsed > 0 else ""
        bar.update(task, advance=1, rate=rate)
        if live is not None:
            live.trial_done(
                ActionParams(row["x_mm"], row["phi_deg"]),
                row["rep"],
                TrialOutcome.from_dict(row["outcome"]),
            )

    with contextlib.ExitStack() as stack:
        live = live_view(stack, rerun, connect, open_live, "recording")
        with bar:
            summary = run_sweep(
                config,
                out,
                workers=workers,
                resume=resume,
                backend=backend,
                on_start=on_start,
                on_result=on_result,
            )
    if live is not None:
        warn(live.warnings)
    if summary.stopped_by is not None and not out.exists():
        raise interrupted(summary.stopped_by, "stopped before the first trial: nothing recorded")
    console.print(summary_line(summary), markup=False, soft_wrap=True)
    if summary.stopped_by is not None:
        resume_command = f"piflog record sim --resume -o {shlex.quote(str(out))}"
        raise interrupted(
            summary.stopped_by,
            f"{summary.complete} of {plural(summary.planned, 'trial')} kept, every shard "
            f"closed; resume with: {resume_command}",
        )


def summary_line(summary: SweepSummary) -> str:
    share = 100.0 * summary.successes / summary.complete if summary.complete else 0.0
    resumed = (
        f" ({summary.already_done} already done, {summary.ran} run now)"
        if summary.already_done
        else ""
    )
    where = f" -> {summary.out_dir}" if summary.out_dir is not None else ""
    return (
        f"{summary.complete}/{plural(summary.planned, 'trial')}{resumed}, "
        f"{plural(summary.successes, 'success', 'successes')} ({share:.1f} %), "
        f"{summary.elapsed_s:.1f} s ({summary.rate:.1f} trials/s, "
        f"{plural(summary.workers, 'worker')}), seed {summary.seed}{where}"
    )


def _resumed_config(
    out: Path,
    scene: SceneConfig | None,
    grid: Grid | None,
    reps: int | None,
    seed: int | None,
    rate: float | None,
) -> SweepConfig:
    """The sweep in ``out`` to finish; an option given must match what it recorded."""
    from piflog.sim.sweep import NotASweepError, ResumeConflictError, resume_config

    try:
        config = resume_config(
            out,
            scene=scene,
            grid=grid,
            reps=reps,
            seed=seed,
            image_rate_hz=rate,
        )
    except ResumeConflictError as exc:
        flag = {"image_rate_hz": "--fps"}.get(exc.name, f"--{exc.name}")
        raise InputError(
            f"{flag} conflicts with {out} (recorded with {exc.recorded}); leave it out to resume"
        ) from None
    except NotASweepError as exc:
        from piflog.learn.run import LEARN_FORMAT

        if exc.recorded_format != LEARN_FORMAT:
            raise
        raise InputError(
            f"{out}: recording is a learning session, not a sweep; resume it with "
            f"piflog learn --resume -o {out}"
        ) from None
    return config
