"""`piflog scene`: write the default scene file, or check one."""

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
            "name and its source in a comment. An existing file is never overwritten."
        ),
    ] = None,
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

    Write the defaults with `piflog scene -o lab.yaml`, edit the numbers (keys left out keep
    their defaults), then run it with `piflog record sim --scene lab.yaml` (or `piflog learn
    --scene lab.yaml`). The scene file has five parts: geometry, drive, noise (with
    crate_pivot: hole, the paper's hole frame, or crate), markers and camera. The whole scene
    is recorded with each session; `piflog info --json` shows it.
    """
    if (out is None) == (check is None):
        raise InputError("piflog scene: give -o FILE to write the defaults, or --check FILE")
    if out is not None:
        SceneConfig().write(out)
        console.print(f"wrote the default scene to {out}", markup=False)
        return
    assert check is not None
    scene = SceneConfig.load(check)
    changed = SceneConfig().differences(scene)
    what = (
        "the defaults"
        if not changed
        else f"{plural(len(changed), 'value')} changed from the defaults"
    )
    console.print(f"{check}: a valid scene, {what}", markup=False)
    for line in changed:
        console.print(f"  {line}", markup=False)
