"""Marker poses from pybullet camera renders (ER_TINY_RENDERER): textured quads placed here
at known poses, and the simulation's own scene camera."""

from __future__ import annotations

import cv2
import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation
from synthetic_markers import default_intrinsics, random_scene

from piflog import transforms as tf
from piflog.model import Pose
from piflog.scene import MarkerConfig, SceneConfig
from piflog.sim.world import Scene
from piflog.vision.detect import MarkerDetector
from piflog.vision.markers import aruco_dictionary

CONFIG = MarkerConfig()
K = default_intrinsics(640, 480, 600.0)


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def textured_quad(cid: int, half: float, png: str, z: float = 0.0) -> int:
    verts = [[-half, half, z], [half, half, z], [half, -half, z], [-half, -half, z]]
    # the tiny renderer samples textures with v up: the image's top-left corner is (0, 1)
    vis = p.createVisualShape(
        p.GEOM_MESH,
        vertices=verts,
        indices=[0, 2, 1, 0, 3, 2],
        uvs=[[0, 1], [1, 1], [1, 0], [0, 0]],
        normals=[[0, 0, 1]] * 4,
        physicsClientId=cid,
    )
    body: int = p.createMultiBody(0, -1, vis, (0, 0, -5), physicsClientId=cid)  # pybullet: Any
    tex = p.loadTexture(png, physicsClientId=cid)
    p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=(1, 1, 1, 1), physicsClientId=cid)
    return body


def test_pose_accuracy_on_pybullet_renders(client, tmp_path):
    """The black square is a quad of its own (its corners are the quad's vertices: the tiny
    renderer's texture interpolation cannot move them) on a white quiet-zone quad; the camera
    renders at 2x and is averaged down (anti-aliasing)."""
    cid, s = client, 2
    white = str(tmp_path / "white.png")
    cv2.imwrite(white, np.full((8, 8, 3), 255, np.uint8))
    bodies = {}
    for marker_id in (1, 2, 3):
        png = str(tmp_path / f"m{marker_id}.png")
        image = cv2.aruco.generateImageMarker(aruco_dictionary(CONFIG), marker_id, 240)
        cv2.imwrite(png, cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
        bodies[marker_id] = (
            textured_quad(cid, 0.025, png),
            textured_quad(cid, 0.0375, white, -0.0005),
        )
    fov_deg = np.degrees(2 * np.arctan((K.height / 2) / K.k[0]))
    view = p.computeViewMatrix([0, 0, 0], [0, 0, 1], [0, -1, 0])  # world = OpenCV camera frame
    proj = p.computeProjectionMatrixFOV(fov_deg, K.width / K.height, 0.05, 3.0)
    detector = MarkerDetector(CONFIG, K)
    rng = np.random.default_rng(3)
    pos_mm, normal_deg, turn_deg, missed = [], [], [], 0
    for _ in range(10):
        scene = random_scene(rng, K, [1, 2, 3], size_m=0.05, distance_m=(0.3, 0.6))
        for m in scene:
            for body in bodies[m.id]:
                p.resetBasePositionAndOrientation(
                    body, m.pose.position_m, m.pose.quaternion_xyzw, physicsClientId=cid
                )
        _, _, rgba, _, _ = p.getCameraImage(
            K.width * s,
            K.height * s,
            view,
            proj,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=cid,
        )
        rgb = np.asarray(rgba, np.uint8).reshape(K.height * s, K.width * s, 4)[:, :, :3]
        frame = cv2.resize(
            cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (K.width, K.height), interpolation=cv2.INTER_AREA
        )
        found = {d.id: d for d in detector.detect(frame)}
        for m in scene:
            d = found.get(m.id)
            if d is None:
                missed += 1
                continue
            pos_mm.append(1000 * np.linalg.norm(np.subtract(d.pose.position_m, m.pose.position_m)))
            r_true, r_det = (
                Rotation.from_quat(m.pose.quaternion_xyzw),
                Rotation.from_quat(d.pose.quaternion_xyzw),
            )
            cos = r_true.as_matrix()[:, 2] @ r_det.as_matrix()[:, 2]
            normal_deg.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
            turn_deg.append(np.degrees((r_true.inv() * r_det).magnitude()))
    print(
        f"pybullet: position median {np.median(pos_mm):.2f} mm, p90 "
        f"{np.percentile(pos_mm, 90):.2f} mm, normal median {np.median(normal_deg):.2f} deg"
    )
    assert missed == 0
    assert np.median(pos_mm) <= 1.5 and np.percentile(pos_mm, 90) <= 4.0
    assert np.median(normal_deg) <= 1.0
    assert np.median(turn_deg) <= 2.0  # the full orientation, not only the normal


def test_sim_scene_camera_markers_detected(tmp_path):
    """The simulation's scene camera: every marker found, and its pose where the scene's
    ground truth has it: within 2 mm (median) and 1 deg of full rotation, per marker
    (measured 0.4-1.3 mm, 0.4-0.5 deg; docs/parts/vision.md)."""
    SceneConfig().markers.write(tmp_path / "markers.yaml")
    config = MarkerConfig.load(tmp_path / "markers.yaml")
    errors: dict[str, list[tuple[float, float]]] = {}
    with Scene() as scene:
        detector = MarkerDetector(config, scene.intrinsics)
        camera_inv = tf.inverse(scene.camera_pose())
        hole = scene.hole_pose()
        rng = np.random.default_rng(0)
        for _ in range(6):
            offset = (
                rng.uniform(-0.04, 0.04),
                rng.uniform(-0.02, 0.02),
                0.18 + rng.uniform(0, 0.05),
            )
            gripper = Pose(tuple(np.add(hole.position_m, offset)), hole.quaternion_xyzw)
            frame, _ = scene.render(gripper)
            truth = scene.ground_truth(gripper)
            found = {d.name: d for d in detector.detect(frame)}
            assert set(found) == {"marker_m1", "marker_m2", "marker_m3"}
            assert found["marker_m3"].size_m == 0.06
            for name, d in found.items():
                t = tf.compose(camera_inv, truth[name])
                off_mm = 1000 * np.linalg.norm(np.subtract(d.pose.position_m, t.position_m))
                turn = tf.compose(tf.inverse(t), d.pose).quaternion_xyzw
                turn_deg = np.degrees(2 * np.arccos(min(1.0, abs(turn[3]))))
                errors.setdefault(name, []).append((off_mm, turn_deg))
    for name, values in errors.items():
        off_mm, turn_deg = np.median(np.array(values), axis=0)
        assert off_mm <= 2.0 and turn_deg <= 1.0, (name, off_mm, turn_deg)
