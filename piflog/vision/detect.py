"""ArUco marker poses: CLAHE on the frame, ``cv2.aruco.ArucoDetector`` with sub-pixel corner
refinement, then both planar pose solutions by ``solvePnPGeneric(SOLVEPNP_IPPE_SQUARE)``.

A square marker seen at an angle has two poses that reproject almost alike (the "flip"). Both
reprojection errors are kept; the better solution is the pose; ``ambiguity_ratio`` =
best error / other error is in (0, 1]: near 1 the two are indistinguishable and a flip is
possible, near 0 the pose is unambiguous.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from piflog.errors import InputError
from piflog.model import CameraIntrinsics, Pose
from piflog.recording.messages import DetectedMarker
from piflog.scene import MarkerConfig
from piflog.transforms import quat_from_rotation_vector
from piflog.vision.markers import aruco_dictionary

CornerRefinement = Literal["apriltag", "subpix", "contour", "none"]


@dataclass(frozen=True)
class DetectorSettings:
    """CLAHE on by default, as in the paper (section 3.1).

    ``corner_refinement``: OpenCV's AprilTag refinement by default. Measured on the same
    frames (docs/parts/vision.md): anti-aliased 5 cm markers at 0.3-0.6 m, median position
    error 0.50 mm against 1.23 mm with SUBPIX (p90 0.72 / 2.51 mm); the simulator's camera
    (hard-edged 30-50 px markers at 0.5-0.7 m) 0.9-1.8 mm against 2.2-6.8 mm; ~1.4x the
    detection time."""

    clahe: bool = True
    clahe_clip_limit: float = 2.0
    clahe_tile_grid: tuple[int, int] = (8, 8)
    corner_refinement: CornerRefinement = "apriltag"


@dataclass(frozen=True)
class MarkerDetection:
    id: int
    name: str  # frame name: marker_m1, ... or marker_<id>
    corners_px: (
        np.ndarray
    )  # 4x2, the detector's order (top-left, top-right, bottom-right, bottom-left)
    size_m: float
    pose: Pose  # marker in camera frame (OpenCV axes)
    rvec: np.ndarray
    tvec: np.ndarray
    reprojection_error_px: float
    alt_reprojection_error_px: float | None
    ambiguity_ratio: float | None

    def to_record(self) -> DetectedMarker:
        """The entry of the ``piflog.MarkerDetections`` message."""
        x, y, z = (float(v) for v in self.pose.position_m)
        qx, qy, qz, qw = (float(v) for v in self.pose.quaternion_xyzw)
        alt, ratio = self.alt_reprojection_error_px, self.ambiguity_ratio
        return DetectedMarker(
            id=self.id,
            name=self.name,
            corners_px=tuple((round(float(x), 3), round(float(y), 3)) for x, y in self.corners_px),
            size_m=self.size_m,
            position_m=(x, y, z),
            quaternion_xyzw=(qx, qy, qz, qw),
            reprojection_error_px=round(self.reprojection_error_px, 5),
            alt_reprojection_error_px=None if alt is None else round(alt, 5),
            ambiguity_ratio=None if ratio is None else round(ratio, 5),
        )

    def to_json(self) -> dict[str, Any]:
        """The entry as JSON (what the live view shows)."""
        return {
            "id": self.id,
            "name": self.name,
            "corners_px": [[round(float(x), 3), round(float(y), 3)] for x, y in self.corners_px],
            "size_m": self.size_m,
            "position_m": [float(v) for v in self.pose.position_m],
            "quaternion_xyzw": [float(v) for v in self.pose.quaternion_xyzw],
            "reprojection_error_px": round(self.reprojection_error_px, 5),
            "alt_reprojection_error_px": None
            if self.alt_reprojection_error_px is None
            else round(self.alt_reprojection_error_px, 5),
            "ambiguity_ratio": None
            if self.ambiguity_ratio is None
            else round(self.ambiguity_ratio, 5),
        }


def marker_object_points(size_m: float) -> np.ndarray:
    """The marker's corners in its own frame, in the detector's order (SOLVEPNP_IPPE_SQUARE's)."""
    h = size_m / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)


def rvec_tvec_pose(rvec: np.ndarray, tvec: np.ndarray) -> Pose:
    t = np.asarray(tvec, float).ravel()
    return Pose(
        (float(t[0]), float(t[1]), float(t[2])),
        quat_from_rotation_vector(np.asarray(rvec, float).ravel()),
    )


class MarkerDetector:
    """Detects the configured markers in BGR or gray frames and estimates their poses."""

    def __init__(
        self,
        markers: MarkerConfig,
        intrinsics: CameraIntrinsics,
        settings: DetectorSettings | None = None,
    ) -> None:
        self.markers = markers
        self.intrinsics = intrinsics
        self.settings = settings or DetectorSettings()
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = getattr(
            cv2.aruco, f"CORNER_REFINE_{self.settings.corner_refinement.upper()}"
        )
        # The default (3 px) lost 2-3 % of fully visible markers on rendered frames (OpenCV 5.1,
        # tests/vision/test_detect.py); 0 found every one, with no duplicate.
        params.minDistanceToBorder = 0
        self._detector = cv2.aruco.ArucoDetector(aruco_dictionary(markers), params)
        self._clahe = (
            cv2.createCLAHE(
                clipLimit=self.settings.clahe_clip_limit,
                tileGridSize=tuple(self.settings.clahe_tile_grid),
            )
            if self.settings.clahe
            else None
        )
        self._k = intrinsics.matrix
        self._d = intrinsics.distortion

    def preprocess(self, frame: np.ndarray) -> np.ndarray:
        """Gray, then CLAHE (when on). The paper applies CLAHE to the tracker's input."""
        gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        return self._clahe.apply(gray) if self._clahe is not None else gray

    def detect(self, frame: np.ndarray) -> list[MarkerDetection]:
        h, w = frame.shape[:2]
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise InputError(
                f"frame is {w}x{h}, the calibration is for {self.intrinsics.width}x"
                f"{self.intrinsics.height}: calibrate at the camera's resolution"
            )
        gray = self.preprocess(frame)
        corners, ids, _ = self._detector.detectMarkers(gray)
        if ids is None:
            return []
        out = []
        for c, marker_id in zip(corners, ids.ravel(), strict=True):
            # AprilTag's refinement puts pixel centres at +0.5 (apriltag issue #121), OpenCV
            # and the intrinsics at integers: measured +0.45 px on both axes here without this
            shift = 0.5 if self.settings.corner_refinement == "apriltag" else 0.0
            detection = self._pose(int(marker_id), np.asarray(c, np.float64).reshape(4, 2) - shift)
            if detection is not None:
                out.append(detection)
        out.sort(key=lambda d: d.id)
        return out

    def _pose(self, marker_id: int, corners: np.ndarray) -> MarkerDetection | None:
        size = self.markers.size_of(marker_id)
        n, rvecs, tvecs, errors = cv2.solvePnPGeneric(
            marker_object_points(size),
            corners,
            self._k,
            self._d,
            flags=cv2.SOLVEPNP_IPPE_SQUARE,
        )
        if n < 1:
            return None
        errs = np.asarray(errors, float).ravel()
        order = np.argsort(errs)
        best = int(order[0])
        alt = float(errs[order[1]]) if n > 1 else None
        err = float(errs[best])
        ratio = None if alt is None else (err / alt if alt > 0 else 1.0)
        rvec, tvec = np.asarray(rvecs[best]).ravel(), np.asarray(tvecs[best]).ravel()
        return MarkerDetection(
            id=marker_id,
            name=self.markers.name_of(marker_id),
            corners_px=corners,
            size_m=size,
            pose=rvec_tvec_pose(rvec, tvec),
            rvec=rvec,
            tvec=tvec,
            reprojection_error_px=err,
            alt_reprojection_error_px=alt,
            ambiguity_ratio=ratio,
        )
