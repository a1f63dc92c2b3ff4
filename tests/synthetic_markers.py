"""Marker images with known poses for the tests and benchmarks: anti-aliased renders.

A high-resolution marker image is warped into the frame by the homography of its pose
(``cv2.warpPerspective``) at ``supersample`` times the resolution, then averaged down
(``INTER_AREA``): each output pixel is the mean over its area, as a real sensor's would be.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from piflog.model import CameraIntrinsics, Pose
from piflog.scene import MarkerConfig
from piflog.vision.markers import aruco_dictionary


@dataclass(frozen=True)
class PlacedMarker:
    id: int
    size_m: float  # the black square's side
    pose: Pose  # marker frame in camera frame


def marker_texture(
    config: MarkerConfig, marker_id: int, *, px: int = 480, quiet: float = 0.25
) -> np.ndarray:
    """The marker (black square of ``px`` pixels) on a white quiet zone ``quiet`` x side wide."""
    square = cv2.aruco.generateImageMarker(aruco_dictionary(config), marker_id, px, borderBits=1)
    pad = round(px * quiet)
    return cv2.copyMakeBorder(square, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)


def render(
    intrinsics: CameraIntrinsics,
    markers: Sequence[PlacedMarker],
    config: MarkerConfig,
    *,
    supersample: int = 4,
    background: int = 110,
    texture_px: int = 480,
    quiet: float = 0.25,
) -> np.ndarray:
    """A gray 8-bit frame of the markers seen by a distortion-free pinhole camera."""
    planes = []
    for m in markers:
        tex = marker_texture(config, m.id, px=texture_px, quiet=quiet)
        planes.append((tex, m.size_m / texture_px, m.pose))
    return render_planes(intrinsics, planes, supersample=supersample, background=background)


def render_planes(
    intrinsics: CameraIntrinsics,
    planes: Sequence[tuple[np.ndarray, float, Pose]],
    *,
    supersample: int = 4,
    background: int = 110,
) -> np.ndarray:
    """Gray textures on planes: each ``(texture, metres per texel, pose)`` is centred on its
    pose's origin, x right and y up as the texture is drawn, z out of its front."""
    s = supersample
    k = intrinsics.matrix.copy()
    # low-res pixel u covers high-res pixels s*u .. s*u+s-1, whose centre is s*u + (s-1)/2
    k[0, 0] *= s
    k[1, 1] *= s
    k[0, 2] = k[0, 2] * s + (s - 1) / 2
    k[1, 2] = k[1, 2] * s + (s - 1) / 2
    size = (intrinsics.width * s, intrinsics.height * s)
    canvas = np.full((size[1], size[0]), background, np.uint8)
    for tex, m_per_px, pose in planes:
        h_px, w_px = tex.shape[:2]
        # texel (col, row) -> plane (x right, y up), metres; texel centres at integer coords
        tex_to_plane = np.array(
            [
                [m_per_px, 0, (0.5 - w_px / 2) * m_per_px],
                [0, -m_per_px, (h_px / 2 - 0.5) * m_per_px],
                [0, 0, 1],
            ]
        )
        r = Rotation.from_quat(pose.quaternion_xyzw).as_matrix()
        t = np.asarray(pose.position_m, float)
        plane_to_img = k @ np.column_stack([r[:, 0], r[:, 1], t])
        cv2.warpPerspective(
            tex,
            plane_to_img @ tex_to_plane,
            size,
            dst=canvas,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_TRANSPARENT,
        )
    return cv2.resize(canvas, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)


def default_intrinsics(width: int = 640, height: int = 480, f: float = 600.0) -> CameraIntrinsics:
    return CameraIntrinsics(
        width=width,
        height=height,
        k=(f, 0.0, (width - 1) / 2, 0.0, f, (height - 1) / 2, 0.0, 0.0, 1.0),
    )


def random_scene(
    rng: np.random.Generator,
    intrinsics: CameraIntrinsics,
    ids: Sequence[int],
    *,
    size_m: float = 0.05,
    distance_m: tuple[float, float] = (0.3, 0.6),
    max_tilt_deg: float = 40.0,
) -> list[PlacedMarker]:
    """Markers side by side across the frame (one column each), at random depth and tilt."""
    k = intrinsics.matrix
    out = []
    n = len(ids)
    for i, marker_id in enumerate(ids):
        u = intrinsics.width * (i + 0.5) / n + rng.uniform(-0.1, 0.1) * intrinsics.width / n
        v = intrinsics.height * rng.uniform(0.35, 0.65)
        z = rng.uniform(*distance_m)
        x = (u - k[0, 2]) / k[0, 0] * z
        y = (v - k[1, 2]) / k[1, 1] * z
        # face the camera (marker z towards -camera z), then tilt about a random in-plane axis
        facing = Rotation.from_euler("x", 180, degrees=True)
        axis_angle = rng.uniform(0, 2 * np.pi)
        tilt = np.deg2rad(rng.uniform(0, max_tilt_deg))
        tilt_rot = Rotation.from_rotvec(
            tilt * np.array([np.cos(axis_angle), np.sin(axis_angle), 0])
        )
        spin = Rotation.from_euler("z", rng.uniform(-180, 180), degrees=True)
        rot = tilt_rot * facing * spin
        q = rot.as_quat()
        out.append(
            PlacedMarker(
                marker_id,
                size_m,
                Pose(
                    (float(x), float(y), float(z)),
                    (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                ),
            )
        )
    return out


def hard_lighting(frame: np.ndarray, rng: np.random.Generator, kind: str) -> np.ndarray:
    """The lighting CLAHE is for: ``dim`` (a dark, low-contrast frame), ``gradient`` (strong
    brightness fall-off across the frame), ``glare`` (a bright washed-out blob over part of the
    scene). Sensor noise is added to each."""
    img: np.ndarray = frame.astype(np.float64)
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == "dim":
        img = img * rng.uniform(0.04, 0.08) + 3.0
    elif kind == "gradient":
        angle = rng.uniform(0, 2 * np.pi)
        ramp = (np.cos(angle) * (xx / w - 0.5) + np.sin(angle) * (yy / h - 0.5)) + 0.5
        img = img * (0.03 + 0.5 * np.clip(ramp, 0, 1) ** 2) + 2.0
    elif kind == "glare":
        cx, cy = rng.uniform(0.2, 0.8) * w, rng.uniform(0.3, 0.7) * h
        blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * (0.35 * w) ** 2))
        # glare lifts the blacks and compresses the contrast under it
        img = img * (1.0 - 0.975 * blob) + 240.0 * blob
    else:
        raise ValueError(f"unknown lighting {kind!r}")
    img += rng.normal(0.0, 0.8, img.shape)
    # numpy's stubs type this Any
    image: np.ndarray = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return image
