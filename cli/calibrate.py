"""`piflog calibrate`: camera intrinsics from chessboard or ChArUco images, as ROS YAML."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from piflog.errors import InputError
from piflog.vision.calibration import Board, calibrate, write_ros_yaml

from .common import err_console, output_option, plural, progress, warn


def command(
    images: Annotated[
        list[Path],
        typer.Argument(help="Images of the board (at least 3, many angles).", show_default=False),
    ],
    board: Annotated[
        str,
        typer.Option(
            "--board",
            help="chessboard:COLSxROWS:SQUARE_M (inner corners, e.g. chessboard:9x6:0.025) or "
            "charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] (squares, e.g. "
            "charuco:7x5:0.04:0.03:DICT_4X4_50).",
            show_default=False,
        ),
    ],
    output: Annotated[Path, output_option("ROS camera_info YAML to write (never overwritten).")],
    camera_name: Annotated[
        str,
        typer.Option(
            "--camera-name",
            help="camera_name in the YAML (a label: recordings always call the camera's frame "
            "'camera').",
        ),
    ] = "camera",
) -> None:
    """Calibrate the camera from board images; writes the ROS camera_info YAML that
    `piflog record real --calib` reads."""
    spec = Board.parse(board)
    if output.exists():
        raise InputError(f"{output}: already exists; not overwritten")
    with progress(transient=True) as bar:
        task = bar.add_task("finding the board", total=len(images), rate="")
        result = calibrate(images, spec, on_image=lambda: bar.advance(task))
    if result.skipped:
        warn(
            [
                f"board not found in {plural(len(result.skipped), 'image')}: "
                f"{', '.join(result.skipped[:5])}"
            ]
        )
    write_ros_yaml(result.intrinsics, output, camera_name=camera_name)
    k = result.intrinsics.k
    err_console.print(
        f"{output}: {plural(len(result.used), 'image')} used, RMS reprojection error "
        f"{result.rms_px:.3f} px; "
        f"fx {k[0]:.1f} fy {k[4]:.1f} cx {k[2]:.1f} cy {k[5]:.1f}",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
