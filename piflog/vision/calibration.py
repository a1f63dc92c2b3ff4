"""Camera intrinsics in and out: ROS ``camera_info`` YAML, OpenCV FileStorage YAML, and a
chessboard / ChArUco calibration that writes the ROS YAML.

The ROS YAML is what ``camera_calibration`` (ROS) writes::

    image_width: 640
    image_height: 480
    camera_name: camera
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}

``camera_name`` is the calibration's own label. Recordings use one frame id for the camera,
``camera`` (:data:`CAMERA_FRAME`): the images, the marker poses' parent and the calibration, so
that Foxglove and Rerun tie them together whatever the YAML calls the camera.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from piflog.errors import InputError
from piflog.files import read_bytes
from piflog.model import CameraIntrinsics

#: The camera's frame id in every recording (``CompressedImage.frame_id``, the parent of
#: ``/markers/poses``, ``CameraCalibration.frame_id``).
CAMERA_FRAME = "camera"

# --------------------------------------------------------------------------- reading


def load_intrinsics(path: str | os.PathLike[str]) -> CameraIntrinsics:
    """Read a ROS camera_info YAML or an OpenCV FileStorage YAML (``%YAML:1.0``)."""
    p = Path(path)
    try:
        text = p.read_text("utf-8")
    except FileNotFoundError:
        raise InputError(f"calibration file {p}: not found") from None
    except (OSError, UnicodeDecodeError):
        raise InputError(f"calibration file {p}: not a readable text file") from None
    if text.lstrip().startswith("%YAML"):
        return _load_opencv(p)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        raise InputError(f"calibration file {p}: not valid YAML") from None
    if not isinstance(data, dict):
        raise InputError(f"calibration file {p}: expected a ROS camera_info YAML mapping")
    return _from_ros(data, where=f"calibration file {p}")


def _matrix(data: dict[str, Any], key: str, size: int | None, where: str) -> tuple[float, ...]:
    value = data.get(key)
    if isinstance(value, dict):
        value = value.get("data")
    try:
        values = tuple(float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key} must hold a list of numbers") from None
    if size is not None and len(values) != size:
        raise InputError(f"{where}: {key} has {len(values)} numbers, expected {size}")
    return values


def _from_ros(data: dict[str, Any], *, where: str) -> CameraIntrinsics:
    missing = [k for k in ("image_width", "image_height", "camera_matrix") if k not in data]
    if missing:
        raise InputError(f"{where}: missing {', '.join(missing)} (expected ROS camera_info YAML)")
    k = _matrix(data, "camera_matrix", 9, where)
    d = (
        _matrix(data, "distortion_coefficients", None, where)
        if "distortion_coefficients" in data
        else ()
    )
    try:
        width, height = int(data["image_width"]), int(data["image_height"])
    except (TypeError, ValueError):
        raise InputError(f"{where}: image_width and image_height must be integers") from None
    return CameraIntrinsics(
        width=width,
        height=height,
        k=k,
        d=d or (0.0,) * 5,
        distortion_model=str(data.get("distortion_model", "plumb_bob")),
        # not camera_name: images, /markers/poses and the calibration share one frame id
        frame_id=CAMERA_FRAME,
    )


#: The names OpenCV's own samples and common tools give the entries.
_CV_KEYS = {
    "matrix": ("camera_matrix", "cameraMatrix", "K", "intrinsic_matrix"),
    "dist": ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D", "distortion"),
    "width": ("image_width", "width", "imageWidth"),
    "height": ("image_height", "height", "imageHeight"),
}


def _load_opencv(p: Path) -> CameraIntrinsics:
    where = f"calibration file {p}"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_YAML)
    if not fs.isOpened():
        raise InputError(f"{where}: OpenCV cannot read it as FileStorage YAML")
    try:

        def node(kind: str) -> cv2.FileNode | None:
            for key in _CV_KEYS[kind]:
                n = fs.getNode(key)
                if not n.empty():
                    return n
            return None

        m, dist = node("matrix"), node("dist")
        if m is None:
            raise InputError(f"{where}: no camera_matrix (or K / cameraMatrix) entry")
        k = np.asarray(m.mat(), dtype=float)
        if k.shape != (3, 3):
            raise InputError(f"{where}: camera matrix is {k.shape}, expected 3x3")
        d = np.zeros(5) if dist is None or dist.mat() is None else np.asarray(dist.mat(), float)
        size = fs.getNode("image_size")
        if not size.empty() and size.isSeq() and size.size() == 2:
            width, height = int(size.at(0).real()), int(size.at(1).real())
        else:
            w, h = node("width"), node("height")
            if w is None or h is None:
                raise InputError(f"{where}: no image_width / image_height (or image_size) entry")
            width, height = int(w.real()), int(h.real())
    finally:
        fs.release()
    return CameraIntrinsics(
        width=width,
        height=height,
        k=tuple(float(v) for v in k.ravel()),
        d=tuple(float(v) for v in d.ravel()),
    )


# --------------------------------------------------------------------------- writing


def ros_yaml(intrinsics: CameraIntrinsics, *, camera_name: str = "camera") -> str:
    k = intrinsics.k
    d = list(intrinsics.d)

    def mat(rows: int, cols: int, data: Sequence[float]) -> dict[str, Any]:
        return {"rows": rows, "cols": cols, "data": [float(v) for v in data]}

    data = {
        "image_width": intrinsics.width,
        "image_height": intrinsics.height,
        "camera_name": camera_name,
        "camera_matrix": mat(3, 3, k),
        "distortion_model": intrinsics.distortion_model,
        "distortion_coefficients": mat(1, len(d), d),
        "rectification_matrix": mat(3, 3, (1, 0, 0, 0, 1, 0, 0, 0, 1)),
        "projection_matrix": mat(3, 4, (k[0], k[1], k[2], 0, k[3], k[4], k[5], 0, 0, 0, 1, 0)),
    }
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def write_ros_yaml(
    intrinsics: CameraIntrinsics, path: str | os.PathLike[str], *, camera_name: str = "camera"
) -> None:
    """Write ROS camera_info YAML; refuses to overwrite."""
    p = Path(path)
    try:
        with open(p, "x", encoding="utf-8") as f:
            f.write(ros_yaml(intrinsics, camera_name=camera_name))
    except FileExistsError:
        raise InputError(f"{p}: already exists; not overwritten") from None
    except FileNotFoundError:
        raise InputError(f"{p}: folder {p.parent} does not exist") from None


# --------------------------------------------------------------------------- calibrating


@dataclass(frozen=True)
class Board:
    """A calibration target.

    ``chessboard:COLSxROWS:SQUARE_M`` counts inner corners (OpenCV's pattern size), e.g.
    ``chessboard:9x6:0.025``. ``charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]`` counts squares,
    e.g. ``charuco:7x5:0.04:0.03:DICT_4X4_50``.
    """

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_4X4_50"

    @classmethod
    def parse(cls, spec: str) -> Board:
        expected = (
            "expected chessboard:COLSxROWS:SQUARE_M (e.g. chessboard:9x6:0.025) or "
            "charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] (e.g. charuco:7x5:0.04:0.03:DICT_4X4_50)"
        )
        parts = spec.strip().split(":")
        kind = parts[0].lower()
        try:
            if kind == "chessboard" and len(parts) == 3:
                cols, rows = (int(v) for v in parts[1].lower().split("x"))
                board = cls("chessboard", cols, rows, float(parts[2]))
            elif kind == "charuco" and len(parts) in (4, 5):
                cols, rows = (int(v) for v in parts[1].lower().split("x"))
                dictionary = parts[4] if len(parts) == 5 else "DICT_4X4_50"
                board = cls("charuco", cols, rows, float(parts[2]), float(parts[3]), dictionary)
            else:
                raise InputError(f"board {spec!r}: {expected}")
        except ValueError:  # int() or float() of a part that is not a number
            raise InputError(f"board {spec!r}: {expected}") from None
        if board.cols < 2 or board.rows < 2 or not board.square_m > 0:
            raise InputError(f"board {spec!r}: at least 2x2 and a square size > 0; {expected}")
        if kind == "charuco" and not 0 < board.marker_m < board.square_m:
            raise InputError(f"board {spec!r}: the marker must be smaller than the square")
        if kind == "charuco" and not hasattr(cv2.aruco, board.dictionary):
            raise InputError(f"board {spec!r}: {board.dictionary!r} is no cv2.aruco dictionary")
        return board

    def chessboard_points(self) -> np.ndarray:
        grid = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        points = np.zeros((len(grid), 3), np.float32)
        points[:, :2] = grid * self.square_m
        return points

    def charuco(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.cols, self.rows), self.square_m, self.marker_m, dictionary
        )


@dataclass(frozen=True)
class CalibrationResult:
    intrinsics: CameraIntrinsics
    rms_px: float
    used: list[str]
    skipped: list[str]


def _read_gray(path: str | os.PathLike[str]) -> np.ndarray:
    """A calibration image, gray. Read here and decoded from memory: cv2.imread logs a warning
    of its own on stderr for a file it cannot open, before the error that says so."""
    try:
        data = read_bytes(path)  # a pipe that never delivers still takes Ctrl-C
    except FileNotFoundError:
        raise InputError(f"calibration image {path}: no such file") from None
    except OSError as exc:
        raise InputError(f"calibration image {path}: cannot be read ({exc.strerror})") from None
    gray = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
    if gray is None:
        raise InputError(f"calibration image {path}: not a readable image")
    return gray


def calibrate(
    images: Sequence[str | os.PathLike[str]],
    board: Board,
    *,
    on_image: Callable[[], None] | None = None,
) -> CalibrationResult:
    """Find the board in each image and solve for K and the plumb_bob distortion.
    ``on_image`` is called after each image (a progress bar)."""
    object_points: list[np.ndarray] = []
    image_points: list[np.ndarray] = []
    used: list[str] = []
    skipped: list[str] = []
    size: tuple[int, int] | None = None
    charuco_detector = (
        cv2.aruco.CharucoDetector(board.charuco()) if board.kind == "charuco" else None
    )
    for path in images:
        gray = _read_gray(path)
        shape = (gray.shape[1], gray.shape[0])
        if size is None:
            size = shape
        elif shape != size:
            raise InputError(
                f"calibration image {path}: {shape[0]}x{shape[1]}, others {size[0]}x{size[1]}"
            )
        if charuco_detector is None:
            found, corners = cv2.findChessboardCorners(  # type: ignore[call-overload]
                gray,
                (board.cols, board.rows),
                cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE,
            )
            if not found:
                skipped.append(str(path))
                if on_image is not None:
                    on_image()
                continue
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
            corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), criteria)
            object_points.append(board.chessboard_points())
            image_points.append(corners.reshape(-1, 2).astype(np.float32))
        else:
            ch_corners, ch_ids, _, _ = charuco_detector.detectBoard(gray)
            if ch_ids is None or len(ch_ids) < 6:
                skipped.append(str(path))
                if on_image is not None:
                    on_image()
                continue
            obj, img = board.charuco().matchImagePoints(ch_corners, ch_ids)  # type: ignore[call-overload]
            object_points.append(obj.reshape(-1, 3).astype(np.float32))
            image_points.append(img.reshape(-1, 2).astype(np.float32))
        used.append(str(path))
        if on_image is not None:
            on_image()
    if size is None:
        raise InputError("calibrate: no images given")
    if len(used) < 3:
        raise InputError(
            f"calibrate: the board was found in {len(used)} of {len(images)} images, need >= 3 "
            f"(board {board.kind} {board.cols}x{board.rows}: check the corner count)"
        )
    rms, k, d, _, _ = cv2.calibrateCamera(object_points, image_points, size, None, None)
    intrinsics = CameraIntrinsics(
        width=size[0],
        height=size[1],
        k=tuple(float(v) for v in np.asarray(k).ravel()),
        d=tuple(float(v) for v in np.asarray(d).ravel()[:5]),
    )
    return CalibrationResult(intrinsics, float(rms), used, skipped)
