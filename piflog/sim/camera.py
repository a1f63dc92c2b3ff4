"""The scene camera: its pinhole model, where it stands, and a frame rendered with pybullet's
tiny renderer. The scene (:mod:`piflog.sim.world`) places the markers and the gripper before
it renders (:meth:`~piflog.sim.world.Scene.render`).
"""

from __future__ import annotations

import numpy as np

from piflog import transforms as tf
from piflog.model import CameraIntrinsics, Pose
from piflog.scene import CameraConfig
from piflog.sim._pybullet import p
from piflog.sim.meshes import MM


def camera_intrinsics(camera: CameraConfig) -> CameraIntrinsics:
    """The camera's pinhole model (OpenCV convention: pixel centres at integers).

    The tiny renderer samples pixel (i, j) at the screen point (i, j), screen x = (NDC x
    + 1) * width / 2, and pybullet flips the rows: the optical axis is at (w / 2,
    h / 2 - 1), not at the image centre ((w - 1) / 2, (h - 1) / 2). Measured: detected
    corners sat +0.45, -0.55 px off the projected truth with the centre."""
    f = camera.focal_px
    k = (f, 0.0, camera.width_px / 2, 0.0, f, camera.height_px / 2 - 1, 0.0, 0.0, 1.0)
    return CameraIntrinsics(width=camera.width_px, height=camera.height_px, k=k, frame_id="camera")


def camera_pose(camera: CameraConfig, crate_rest: Pose) -> Pose:
    """world <- camera, OpenCV axes (x right, y down, z forward): the camera stands still,
    placed relative to the crate's rest pose."""
    eye = np.array(tf.apply(crate_rest, tuple(v * MM for v in camera.eye_mm)))
    target = np.array(tf.apply(crate_rest, tuple(v * MM for v in camera.target_mm)))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, (0.0, 0.0, 1.0))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return Pose(tuple(eye), tf.quat_from_matrix(np.column_stack([x, y, z])))


def render_bgr(cid: int, camera: CameraConfig, pose: Pose) -> np.ndarray:
    """A frame of pybullet client ``cid`` seen by ``camera`` at ``pose`` (world <- camera,
    OpenCV axes), with ER_TINY_RENDERER: a BGR uint8 array."""
    import cv2

    eye = np.array(pose.position_m)
    rot = tf.matrix_from_quat(pose.quaternion_xyzw)
    view = p.computeViewMatrix(
        eye.tolist(), (eye + rot[:, 2]).tolist(), (-rot[:, 1]).tolist(), physicsClientId=cid
    )
    proj = p.computeProjectionMatrixFOV(
        camera.fov_y_deg,
        camera.width_px / camera.height_px,
        camera.near_m,
        camera.far_m,
        physicsClientId=cid,
    )
    _, _, rgba, _, _ = p.getCameraImage(
        camera.width_px,
        camera.height_px,
        view,
        proj,
        renderer=p.ER_TINY_RENDERER,
        flags=p.ER_NO_SEGMENTATION_MASK,
        physicsClientId=cid,
    )
    img = np.asarray(rgba, dtype=np.uint8).reshape(camera.height_px, camera.width_px, 4)
    return cv2.cvtColor(img, cv2.COLOR_RGBA2BGR)
