"""The markers file of a real session: `piflog scene --markers -o FILE` writes it, and
`piflog record real --markers` takes it or a whole scene file (its markers section), on real
frames rendered with those markers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from synthetic_markers import default_intrinsics, random_scene, render

from piflog.cli.main import main
from piflog.recording import open_dataset
from piflog.scene import MarkerConfig, SceneConfig
from piflog.vision.calibration import write_ros_yaml


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two frames of the scene's markers (M3 the 6 cm one), a calibration and a plan."""
    d = tmp_path_factory.mktemp("lab")
    k, markers = default_intrinsics(), SceneConfig().markers
    rng = np.random.default_rng(7)
    (d / "frames").mkdir()
    for i in range(2):
        frame = render(k, random_scene(rng, k, [1, 2, 3]), markers, supersample=2)
        cv2.imwrite(str(d / "frames" / f"f{i:03d}.jpg"), frame)
    write_ros_yaml(k, d / "camera.yaml")
    (d / "plan.csv").write_text("x_mm,phi_deg,trials\n3.5,5,2\n")
    return d


def record(lab: Path, markers: Path, out: Path) -> int:
    code: int = main(  # piflog.cli is Any to mypy (pyproject's [tool.mypy])
        ["record", "real", "--source", str(lab / "frames"), "--calib", str(lab / "camera.yaml"),
         "--markers", str(markers), "--plan", str(lab / "plan.csv"), "-o", str(out),
         "--no-prompt", "--frames-per-trial", "1", "--fast"]
    )  # fmt: skip
    return code


@pytest.mark.parametrize("kind", ["markers file", "scene file"])
def test_record_real_takes_a_markers_file_or_a_scene_file(
    lab: Path, tmp_path: Path, kind: str
) -> None:
    given = tmp_path / "lab.yaml"
    if kind == "markers file":
        assert main(["scene", "--markers", "-o", str(given)]) == 0
    else:
        assert main(["scene", "-o", str(given)]) == 0  # the whole scene: its markers section
    out = tmp_path / "real.mcap"
    assert record(lab, given, out) == 0
    (session,) = open_dataset(out).sessions()
    assert MarkerConfig.from_dict(session.markers) == SceneConfig().markers
    assert open_dataset(out).trials().height == 2


def test_record_real_refuses_a_scene_file_without_markers(
    capsys: pytest.CaptureFixture[str], lab: Path, tmp_path: Path
) -> None:
    given = tmp_path / "geometry.yaml"
    given.write_text("geometry: {hole_clearance_mm: 3}\n")
    out = tmp_path / "real.mcap"
    capsys.readouterr()
    assert record(lab, given, out) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"scene file {given}: has no markers section" in err, err
    assert not out.exists()
