"""`piflog scene`: print or write the default scene file (or its markers file), or check one."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from piflog.errors import InputError
from piflog.scene import SceneConfig

from .common import console, out_option, plural


def command(
    out: Annotated[
        Path | None,
        out_option(
            "Write the default scene here as YAML, every number with its unit in its "
            "name and its source in a comment (with --markers: the markers file). An existing "
            "file is never overwritten. Without -o (and --check) the YAML is printed."
        ),
    ] = None,
    markers: Annotated[
        bool,
        typer.Option(
            "--markers",
            help="The markers file instead: the scene's markers section (dictionary, size_m, "
            "ids, sizes_m) for `piflog record real --markers FILE`.",
        ),
    ] = False,
    check: Annotated[
        Path | None,
        typer.Option(
            "--check",
            help="Validate a scene file (keys, types, geometry) and print what differs from "
            "the defaults.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """A lab's own setup as data: crate, bottle, gripper stiffness, noise, markers, camera.

    `piflog scene` prints the default scene; write it with `piflog scene -o lab.yaml`, edit
    the numbers (keys left out keep their defaults), then run it with `piflog record sim
    --scene lab.yaml` (or `piflog learn --scene lab.yaml`). The scene file has five parts:
    geometry, drive, noise (with crate_pivot: hole, the paper's hole frame, or crate),
    markers and camera. The whole scene is recorded with each session; `piflog info --json`
    shows it.

    `piflog scene --markers -o markers.yaml` writes the markers section alone, the markers
    file of a real session (`piflog record real --markers`, which also takes a scene file
    and reads its markers section).
    """
    if check is not None and (out is not None or markers):
        raise InputError(
            "piflog scene: --check FILE checks a scene file; -o FILE and --markers write one: "
            "give one of them"
        )
    if check is not None:
        _check(check)
        return
    scene = SceneConfig()
    text = scene.markers.to_yaml() if markers else scene.to_yaml()
    if out is None:
        typer.echo(text, nl=False)
        return
    if markers:
        scene.markers.write(out)
        console.print(f"wrote the default scene's markers file to {out}", markup=False)
    else:
        scene.write(out)
        console.print(f"wrote the default scene to {out}", markup=False)


def _check(path: Path) -> None:
    scene = SceneConfig.load(path)
    changed = SceneConfig().differences(scene)
    what = (
        "the defaults"
        if not changed
        else f"{plural(len(changed), 'value')} changed from the defaults"
    )
    console.print(f"{path}: a valid scene, {what}", markup=False)
    for line in changed:
        console.print(f"  {line}", markup=False)
