"""`piflog record sim`: the paper's Peg-in-Hole sweep in pybullet, every trial recorded."""

from __future__ import annotations

import contextlib
import secrets
from pathlib import Path
from typing import Annotated, Any

import typer

from cli.common import ConnectOption, RerunOption, console, progress
from piflog.errors import InputError
from piflog.model import ActionParams, Grid, TrialOutcome
from piflog.scene import SceneConfig


def command(
    out: Annotated[
        Path | None,
        typer.Option(
            "-o",
            "--out",
            help="Output folder (one MCAP shard per worker). Default: "
            "recordings/sweep-<UTC timestamp>/. An existing folder is refused unless --resume.",
            show_default=False,
        ),
    ] = None,
    scene: Annotated[
        Path | None,
        typer.Option(
            "--scene",
            help="A scene file (YAML; `piflog scene -o FILE` writes the defaults): crate, "
            "bottle, drive, noise, markers, camera. Default: the built-in scene. Recorded "
            "with the session; a --resume runs the recorded scene.",
            show_default=False,
        ),
    ] = None,
    grid: Annotated[
        str | None,
        typer.Option(
            "--grid",
            help="paper (13 x 45 cells), coarse (7 x 12) or a SPEC like "
            "'x=-30:30:5,phi=-44:44:2', 'x=3.5,phi=5', 'x=-10|0|3.5,phi=-30:30:10' (mm, deg). "
            "Default: paper.",
            show_default=False,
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
        typer.Option(
            "--seed",
            help="Session seed; each trial's noise seed derives from it, the "
            "cell and the repetition. Default: a random one (printed and recorded).",
            show_default=False,
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            help="Worker processes (Ray actors). Default: every core.",
            show_default=False,
        ),
    ] = None,
    images: Annotated[
        bool,
        typer.Option(
            "--images", help="Render camera frames into the recording (slow: for small sweeps)."
        ),
    ] = False,
    fps: Annotated[
        float, typer.Option("--fps", help="Frames per second of simulated time with --images.")
    ] = 10.0,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Finish the sweep in -o DIR: run only the trials not yet "
            "complete there, into new shard files. Grid, reps, seed, noise and scene come "
            "from DIR.",
        ),
    ] = False,
    backend: Annotated[
        str,
        typer.Option(
            "--backend",
            help="local (process pool) or ray (extra piflog\\[ray]; RAY_ADDRESS selects a "
            "cluster).",
        ),
    ] = "local",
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
    """
    # imported here: pybullet (which prints a banner) loads only for this command
    from piflog.sim.sweep import (
        SweepConfig,
        check_new_out_dir,
        default_out_dir,
        resume_config,
        run_sweep,
    )

    if reps is not None and reps < 1:
        raise InputError(f"--reps {reps}: expected an integer >= 1")
    if workers is not None and workers < 1:
        raise InputError(f"--workers {workers}: expected an integer >= 1")
    if fps <= 0:
        raise InputError(f"--fps {fps}: expected a number of frames per second > 0")
    if backend not in ("local", "ray"):
        raise InputError(f"--backend {backend!r}: expected local or ray")
    if blind and not servo:
        raise InputError("--blind needs --servo (it skips the servo's final crate update)")
    parsed_grid = Grid.parse(grid) if grid is not None else None
    scene_config = SceneConfig.load(scene) if scene is not None else None
    if resume:
        if out is None:
            raise InputError("--resume needs -o DIR: the sweep folder to finish")
        config = resume_config(
            out,
            scene=scene_config,
            grid=parsed_grid,
            reps=reps,
            seed=seed,
            image_rate_hz=(fps if images else None),
        )
    else:
        config = SweepConfig.new(
            parsed_grid or Grid.paper(),
            reps=5 if reps is None else reps,
            seed=secrets.randbelow(2**31) if seed is None else seed,
            scene=scene_config or SceneConfig(),
            image_rate_hz=fps if images else 0.0,
            servo=servo,
            blind=blind,
        )
        if out is None:
            out = default_out_dir()
            out.parent.mkdir(parents=True, exist_ok=True)
        check_new_out_dir(out)
    live: Any = None
    if rerun or connect:
        from piflog.viz.live import LiveSweep

        live = LiveSweep(config.grid, spawn=rerun, connect=connect)
    bar = progress()
    task = bar.add_task("sweep", total=None, rate="")
    state = {"done": 0}

    def on_start(to_run: int, already: int) -> None:
        bar.update(task, total=to_run)
        if already:
            console.print(
                f"resuming {out}: {already} trials complete, {to_run} to run", markup=False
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
        if live is not None:
            stack.callback(live.close)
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
    console.print(summary.line(), markup=False, soft_wrap=True)
