"""Calibration files in and out, and `piflog calibrate` on board images rendered here."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from synthetic_markers import render_planes

from piflog.errors import InputError
from piflog.model import CameraIntrinsics, Pose
from piflog.vision.calibration import Board, load_intrinsics, ros_yaml, write_ros_yaml

TRUE = CameraIntrinsics(640, 480, (610.0, 0.0, 322.0, 0.0, 605.0, 236.0, 0.0, 0.0, 1.0))


def board_poses(rng: np.random.Generator, n: int) -> list[Pose]:
    poses = []
    for _ in range(n):
        rot = (
            Rotation.from_euler("xy", rng.uniform(-30, 30, 2), degrees=True)
            * Rotation.from_euler("x", 180, degrees=True)
            * Rotation.from_euler("z", rng.uniform(-20, 20), degrees=True)
        )
        qx, qy, qz, qw = (float(v) for v in rot.as_quat())
        poses.append(
            Pose(
                (rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), rng.uniform(0.45, 0.6)),
                (qx, qy, qz, qw),
            )
        )
    return poses


def chessboard_texture(cols: int, rows: int, px: int) -> np.ndarray:
    """(cols + 1) x (rows + 1) squares (cols x rows inner corners) on a white margin."""
    squares = (np.indices((rows + 1, cols + 1)).sum(axis=0) % 2 * 255).astype(np.uint8)
    board = np.kron(squares, np.ones((px, px), np.uint8))
    return cv2.copyMakeBorder(board, px, px, px, px, cv2.BORDER_CONSTANT, value=255)


def test_calibrate_chessboard_renders(tmp_path, run_cli):
    rng = np.random.default_rng(4)
    tex = chessboard_texture(9, 6, 40)
    paths = []
    for i, pose in enumerate(board_poses(rng, 10)):
        frame = render_planes(TRUE, [(tex, 0.025 / 40, pose)], supersample=3, background=90)
        paths.append(tmp_path / f"board{i:02d}.png")
        cv2.imwrite(str(paths[-1]), frame)
    out = tmp_path / "camera.yaml"
    r = run_cli("calibrate", *map(str, paths), "--board", "chessboard:9x6:0.025", "-o", str(out))
    assert r.returncode == 0, r.stderr
    got = load_intrinsics(out)
    assert (got.width, got.height) == (640, 480)
    k = np.array(got.k).reshape(3, 3)
    assert k[0, 0] == pytest.approx(610, rel=0.01) and k[1, 1] == pytest.approx(605, rel=0.01)
    assert k[0, 2] == pytest.approx(322, abs=4) and k[1, 2] == pytest.approx(236, abs=4)
    data = yaml.safe_load(out.read_text())
    assert set(data) >= {
        "image_width",
        "image_height",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
    }
    assert data["camera_matrix"]["rows"] == 3 and len(data["projection_matrix"]["data"]) == 12
    r = run_cli("calibrate", *map(str, paths), "--board", "chessboard:9x6:0.025", "-o", str(out))
    assert r.returncode == 2 and "not overwritten" in r.stderr
    r = run_cli(
        "calibrate",
        *map(str, paths),
        "--board",
        "chessboard:8x5:0.025",
        "-o",
        str(tmp_path / "x.yaml"),
    )
    assert r.returncode == 2 and "found in 0 of 10" in r.stderr


def test_calibrate_charuco_renders(tmp_path):
    from piflog.vision.calibration import calibrate

    board = Board.parse("charuco:7x5:0.04:0.03:DICT_4X4_50")
    tex = board.charuco().generateImage((7 * 60, 5 * 60), marginSize=40)
    rng = np.random.default_rng(8)
    paths = []
    for i, pose in enumerate(board_poses(rng, 8)):
        p = Pose(
            (pose.position_m[0], pose.position_m[1], pose.position_m[2] + 0.2), pose.quaternion_xyzw
        )
        frame = render_planes(TRUE, [(tex, 0.04 / 60, p)], supersample=3, background=90)
        paths.append(tmp_path / f"charuco{i}.png")
        cv2.imwrite(str(paths[-1]), frame)
    result = calibrate(paths, board)
    assert len(result.used) >= 6
    assert result.intrinsics.k[0] == pytest.approx(610, rel=0.02)


def test_ros_and_opencv_yaml_read(tmp_path):
    ros = tmp_path / "ros.yaml"
    write_ros_yaml(TRUE, ros)
    assert load_intrinsics(ros) == TRUE
    with pytest.raises(InputError, match="already exists"):
        write_ros_yaml(TRUE, ros)
    cv = tmp_path / "cv.yaml"
    fs = cv2.FileStorage(str(cv), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", np.array([[900.0, 0, 640], [0, 901, 360], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[0.1, -0.2, 0.001, 0.002, 0.05]]))
    fs.release()
    got = load_intrinsics(cv)
    assert (got.width, got.height) == (1280, 720) and got.k[4] == 901 and got.d[1] == -0.2
    bad = tmp_path / "bad.yaml"
    bad.write_text(ros_yaml(TRUE).replace("image_width: 640\n", ""))
    with pytest.raises(InputError, match="missing image_width"):
        load_intrinsics(bad)
    for spec in ("chessboard:9x6", "charuco:7x5:0.04:0.05", "dots:3x3:1"):
        with pytest.raises(InputError, match="board"):
            Board.parse(spec)
