"""`piflog path`: the action's waypoints for one parameter set, in the hole frame."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from piflog.model import ActionParams
from piflog.scene import SceneConfig
from piflog.sim.path import interference_mm, plan

from .common import console, scene_option, warn


def command(
    x: Annotated[
        float,
        typer.Option(
            "--x",
            help="Lateral offset x (mm) of the bottle-bottom centre from the hole axis at "
            "the touch.",
        ),
    ],
    phi: Annotated[
        float,
        typer.Option(
            "--phi",
            help="Initial tilt phi (deg) of the bottle axis about the hole's +y axis (top "
            "towards +x).",
        ),
    ],
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help="Print JSON (waypoints, pivot, frames, interference_mm) instead of a table.",
        ),
    ] = False,
    scene: Annotated[
        Path | None,
        scene_option(
            "A scene file (`piflog scene -o FILE`): its bottle, hole and distances. "
            "Default: the built-in scene."
        ),
    ] = None,
) -> None:
    """Print the four-step Peg-in-Hole path (paper 3.2) for one (x, phi) in the hole frame.

    Hole frame: origin at the centre of the hole's top opening, z up the hole axis. Each waypoint
    is the pose of the bottle frame (centre of the bottle bottom, z up its axis) at the end of a
    phase: approach (start, 50 mm above the rim), first_linear (touch), circular (upright),
    second_linear (inside). Signs and a drawing: docs/parts/sim.md.

    The last line says whether the nominal path (rigid geometry, no pose noise) ever overlaps
    the crate deck beyond the hole's edges, and by how much at the deepest.

    A set outside what the scene's geometry allows (|x| beyond half the hole pitch, |phi| of
    90 deg or more) is warned about; its path is printed all the same.
    """
    geom = (SceneConfig.load(scene) if scene is not None else SceneConfig()).geometry
    outside = geom.out_of_range(x, phi)
    if outside is not None:
        warn([f"{outside}: the path is computed all the same"])
    path = plan(ActionParams(x, phi), geom)
    waypoints = path.to_dicts()
    overlap = interference_mm(path, geom)
    if as_json:
        out = {
            "x_mm": x,
            "phi_deg": phi,
            "frame": "hole: origin at the centre of the hole's top opening, z up the hole axis",
            "pose_of": "bottle: centre of the bottle bottom, z up the bottle axis",
            "touch": path.touch.kind,
            "pivot_m": [path.touch.pivot_x_mm / 1000, 0.0, path.touch.pivot_z_mm / 1000],
            "rotation_axis": [0.0, 1.0, 0.0],
            "waypoints": waypoints,
            "interference_mm": round(overlap, 3),
            "geometry": {
                "bottle_radius_mm": geom.bottle_radius_mm,
                "hole_radius_mm": geom.hole_radius_mm,
                "approach_height_mm": geom.approach_height_mm,
                "insertion_depth_mm": geom.insertion_depth_mm,
            },
        }
        typer.echo(json.dumps(out, indent=2))
        return
    console.print(
        f"path for x={x:g} mm, phi={phi:g} deg (hole frame, bottle-bottom pose); "
        f"touch: {path.touch.kind}",
        markup=False,
        soft_wrap=True,
    )
    console.print(
        f"{'phase ends':<14} {'x mm':>9} {'y mm':>9} {'z mm':>9} {'tilt deg':>9}", markup=False
    )
    for w in path.waypoints:
        px, py, pz = w.position_mm
        console.print(
            f"{w.phase:<14} {px:9.3f} {py:9.3f} {pz:9.3f} {w.tilt_deg:9.3f}", markup=False
        )
    console.print(
        f"circular motion about the pivot ({path.touch.pivot_x_mm:.3f}, 0, "
        f"{path.touch.pivot_z_mm:.3f}) mm, "
        "axis +y",
        markup=False,
    )
    console.print(_interference_line(overlap), markup=False, soft_wrap=True)


def _interference_line(overlap_mm: float) -> str:
    """What the rigid geometry says of the nominal path: whether the bottle's outline ever
    overlaps the crate deck beyond the hole's edges (no pose noise, no compliance)."""
    if overlap_mm <= 1e-9:
        return "nominal path (rigid geometry, no pose noise): clear of the crate deck"
    return (
        f"nominal path (rigid geometry, no pose noise): overlaps the crate deck by "
        f"{overlap_mm:.1f} mm at the deepest; the simulator's contact decides whether it goes in"
    )
