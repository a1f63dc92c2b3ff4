"""Marker poses from rendered frames with known ground truth (OpenCV warp, anti-aliased)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from synthetic_markers import (
    PlacedMarker,
    default_intrinsics,
    hard_lighting,
    random_scene,
    render,
)

from piflog.errors import InputError
from piflog.scene import MarkerConfig
from piflog.vision.detect import DetectorSettings, MarkerDetector

CONFIG = MarkerConfig(dictionary="DICT_4X4_50", size_m=0.05, ids={"m1": 1, "m2": 2, "m3": 3})
K = default_intrinsics(640, 480, 600.0)


def normal(q: tuple[float, ...]) -> np.ndarray:
    z_axis: np.ndarray = Rotation.from_quat(q).as_matrix()[:, 2]  # scipy is Any to mypy
    return z_axis


def errors(scenes: list[list[PlacedMarker]], frames: list[np.ndarray], detector: MarkerDetector):
    pos_mm, normal_deg, missed = [], [], 0
    for scene, frame in zip(scenes, frames, strict=True):
        found = {d.id: d for d in detector.detect(frame)}
        for m in scene:
            d = found.get(m.id)
            if d is None:
                missed += 1
                continue
            pos_mm.append(1000 * np.linalg.norm(np.subtract(d.pose.position_m, m.pose.position_m)))
            cos = float(normal(d.pose.quaternion_xyzw) @ normal(m.pose.quaternion_xyzw))
            normal_deg.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.array(pos_mm), np.array(normal_deg), missed


@pytest.fixture(scope="module")
def rendered():
    rng = np.random.default_rng(20261214)
    scenes = [
        random_scene(rng, K, [1, 2, 3], size_m=0.05, distance_m=(0.3, 0.6)) for _ in range(40)
    ]
    return scenes, [render(K, s, CONFIG) for s in scenes]


def test_pose_accuracy_on_antialiased_renders(rendered):
    scenes, frames = rendered
    pos_mm, normal_deg, missed = errors(scenes, frames, MarkerDetector(CONFIG, K))
    assert missed == 0, f"{missed} of {3 * len(scenes)} markers not detected"
    median, p90 = float(np.median(pos_mm)), float(np.percentile(pos_mm, 90))
    print(
        f"position error median {median:.2f} mm, p90 {p90:.2f} mm; normal median "
        f"{np.median(normal_deg):.2f} deg over {len(pos_mm)} markers"
    )
    assert median <= 0.5
    assert p90 <= 1.0
    assert float(np.median(normal_deg)) <= 1.0


def test_detections_carry_both_solutions_and_ambiguity(rendered):
    _, frames = rendered
    detections = MarkerDetector(CONFIG, K).detect(frames[0])
    assert [d.name for d in detections] == ["marker_m1", "marker_m2", "marker_m3"]
    for d in detections:
        j = d.to_json()
        assert j["alt_reprojection_error_px"] is not None
        assert j["reprojection_error_px"] <= j["alt_reprojection_error_px"]
        assert 0 < j["ambiguity_ratio"] <= 1
        assert len(j["corners_px"]) == 4 and len(j["quaternion_xyzw"]) == 4
        assert j["size_m"] == 0.05


def test_corner_refinement_is_what_makes_it_accurate(rendered):
    """AprilTag refinement (the default) beats SUBPIX, which beats none (measured 0.16, 1.23
    and ~4.8 mm median on these frames)."""
    scenes, frames = rendered

    def median_mm(method: str) -> float:
        settings = DetectorSettings(corner_refinement=method)  # type: ignore[arg-type]
        return float(np.median(errors(scenes, frames, MarkerDetector(CONFIG, K, settings))[0]))

    assert median_mm("apriltag") < median_mm("subpix") < median_mm("none")


def test_unlisted_id_is_kept_and_per_marker_size_is_used():
    config = MarkerConfig(size_m=0.05, ids={"m1": 1, "m2": 2, "m3": 3}, sizes_m={"m3": 0.04})
    rng = np.random.default_rng(7)
    for _ in range(5):
        placed = random_scene(rng, K, [3, 7], distance_m=(0.3, 0.45))
        scene = [PlacedMarker(3, 0.04, placed[0].pose), PlacedMarker(7, 0.05, placed[1].pose)]
        found = {d.name: d for d in MarkerDetector(config, K).detect(render(K, scene, config))}
        assert set(found) == {"marker_m3", "marker_7"}
        assert found["marker_m3"].size_m == 0.04
        for d, m in ((found["marker_m3"], scene[0]), (found["marker_7"], scene[1])):
            assert np.linalg.norm(np.subtract(d.pose.position_m, m.pose.position_m)) < 0.004


def test_clahe_detects_at_least_as_many_and_more_under_hard_lighting(rendered):
    _, frames = rendered
    on = MarkerDetector(CONFIG, K)
    off = MarkerDetector(CONFIG, K, DetectorSettings(clahe=False))
    assert sum(map(len, map(on.detect, frames))) >= sum(map(len, map(off.detect, frames)))
    rng = np.random.default_rng(99)
    total_on = total_off = total = 0
    for kind in ("dim", "gradient", "glare"):
        hard = [hard_lighting(f, rng, kind) for f in frames[:15]]
        n_on = sum(len(on.detect(f)) for f in hard)
        n_off = sum(len(off.detect(f)) for f in hard)
        print(f"{kind}: CLAHE {n_on}/{3 * len(hard)}, without {n_off}/{3 * len(hard)}")
        assert n_on >= n_off, kind
        total_on, total_off, total = total_on + n_on, total_off + n_off, total + 3 * len(hard)
    assert total_on > total_off
    assert total_on >= 0.9 * total


def test_markers_file_round_trip_and_errors(tmp_path):
    path = tmp_path / "markers.yaml"
    path.write_text(
        "dictionary: DICT_5X5_100\nsize_m: 0.06\nids: {m1: 10, m2: 11, m3: 12}\n"
        "sizes_m: {m3: 0.03}\n"
    )
    config = MarkerConfig.load(path)
    assert config.size_of(12) == 0.03 and config.size_of(10) == 0.06 and config.size_of(99) == 0.06
    assert config.name_of(11) == "marker_m2" and config.name_of(99) == "marker_99"
    config.write(tmp_path / "again.yaml")
    assert MarkerConfig.load(tmp_path / "again.yaml") == config
    bad = tmp_path / "bad.yaml"
    for text in (
        "dictionary: DICT_NOPE\nids: {m1: 1}\n",
        "ids: {m1: 1, m2: 1}\n",
        "size_m: -1\nids: {m1: 1}\n",
        "size: 1\nids: {m1: 1}\n",
        "[1, 2]\n",
    ):
        bad.write_text(text)
        with pytest.raises(InputError, match="markers"):
            MarkerConfig.load(bad)
    with pytest.raises(InputError, match="not found"):
        MarkerConfig.load(tmp_path / "absent.yaml")


def test_frame_size_must_match_the_calibration():
    with pytest.raises(InputError, match="frame is 320x240, the calibration is for 640x480"):
        MarkerDetector(CONFIG, K).detect(np.zeros((240, 320), np.uint8))
