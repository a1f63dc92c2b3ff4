"""A real session from a file (an image folder, a video): it stands still while the operator
is asked, and a frame it cannot take ends the session saying what the closed file kept (real
images on disk, real MCAP files read back)."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from synthetic_markers import default_intrinsics

from piflog.model import ActionParams
from piflog.recording import SessionInfo, open_dataset
from piflog.recording.messages import MarkerDetectionsRecord
from piflog.scene import MarkerConfig
from piflog.sessions.plan import PlannedTrial
from piflog.sessions.real import record_real
from piflog.vision.calibration import write_ros_yaml
from piflog.vision.detect import MarkerDetector
from piflog.vision.sources import FrameSource, ImageFolderSource, VideoSource

K = default_intrinsics()
FPS = 20.0


def gray_frames(folder: Path, count: int, odd: dict[int, tuple[int, int]] | None = None) -> Path:
    """``count`` PNG frames 640x480 (frame i: (w, h) from ``odd`` instead), each its own
    shade."""
    folder.mkdir()
    for i in range(count):
        w, h = (odd or {}).get(i, (K.width, K.height))
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((h, w), 40 + 3 * i, np.uint8))
    return folder


def slow_operator(answers: list[str], said: list[str]):
    """An operator who takes 0.4 s at each prompt and records each trial for 0.25 s."""

    def ask(prompt: str) -> str:
        said.append(prompt)
        if prompt.startswith("Recording"):
            time.sleep(0.25)
            return ""
        time.sleep(0.4)
        return answers.pop(0) if prompt.startswith("d [") else ""

    return ask


@pytest.mark.parametrize("kind", ["folder", "video"])
def test_a_file_stands_still_while_the_operator_is_asked(tmp_path, kind):
    """Issue 27.11: a 12 s clip gave one trial, the video playing through every prompt. Here
    1.5 s of frames and three trials of 0.25 s, each behind two prompts of 0.4 s (2.4 s of
    prompts in all): the file plays only while a trial records, so all three are recorded,
    back to back on the file's own clock."""
    frames = gray_frames(tmp_path / "frames", 30)
    source: FrameSource
    if kind == "folder":
        source = ImageFolderSource(frames, fps=FPS, realtime=True)
    else:
        video = tmp_path / "clip.avi"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), FPS, (640, 480))
        for f in sorted(frames.iterdir()):
            image = cv2.imread(str(f))
            assert image is not None, f
            writer.write(image)
        writer.release()
        source = VideoSource(video, realtime=True)
    out = tmp_path / "s.mcap"
    said: list[str] = []
    result = record_real(
        out,
        SessionInfo(source="real"),
        source,
        MarkerDetector(MarkerConfig(), K),
        [PlannedTrial(ActionParams(0, 0), rep) for rep in (1, 2, 3)],
        ask=slow_operator(["5", "4", "3"], said),
        tell=said.append,
    )
    assert not result.source_ended, said
    assert [t.complete for t in result.trials] == [True, True, True], said
    assert source.realtime  # given back as it was
    ds = open_dataset(out)
    table = ds.trials()
    assert table["d"].to_list() == [5, 4, 3]
    # each trial ~0.25 s of a 20 fps file: ~5 frames (the scheduler may stretch a sleep)
    counts = [t.frames for t in result.trials]
    assert all(3 <= n <= 10 for n in counts), counts
    # frames follow on from trial to trial: nothing plays away between them
    indices = []
    for trial in table["trial"].to_list():
        spans = table.filter(table["trial"] == trial).row(0, named=True)
        for m in ds.messages(out, trial, ["/piflog/markers/detections"]):
            assert spans["start_ns"] <= m.log_time_ns <= spans["end_ns"]
            indices.append(m.data.frame if isinstance(m.data, MarkerDetectionsRecord) else -1)
    assert indices == list(range(indices[0], indices[0] + len(indices))), indices
    assert indices[0] <= 1 and result.frames_idle <= 2, (indices, result.frames_idle)


def test_a_frame_size_change_mid_folder_says_what_is_kept(tmp_path, capsys):
    """Issue 27.11: the session aborted (exit 2) leaving a partial .mcap without saying so.
    Now the one-line error names the frame and its image, and says the recording so far is
    kept, where, and with how many trials; the file reads back whole."""
    from piflog.cli.main import main

    frames = gray_frames(tmp_path / "frames", 8, odd={5: (320, 240)})
    write_ros_yaml(K, tmp_path / "camera.yaml")
    MarkerConfig().write(tmp_path / "markers.yaml")
    (tmp_path / "plan.csv").write_text("x_mm,phi_deg,trials\n0,0,4\n")
    out = tmp_path / "cut.mcap"
    capsys.readouterr()
    code = main(
        ["record", "real", "--source", str(frames), "--calib", str(tmp_path / "camera.yaml"),
         "--markers", str(tmp_path / "markers.yaml"), "--plan", str(tmp_path / "plan.csv"),
         "--no-prompt", "--frames-per-trial", "2", "--fast", "-o", str(out)]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("piflog: error: "), err
    assert "frame 5 (image 005.png)" in err and "frame is 320x240" in err, err
    assert (
        f"the recording so far is kept: {out} with 2 finished trials (trial 3, in progress, "
        "kept incomplete)" in err
    ), err
    ds = open_dataset(out)
    assert ds.warnings == []  # closed with its summary
    assert ds.trials()["trial"].to_list() == [1, 2]
    assert ds.trials(include_incomplete=True)["complete"].to_list() == [True, True, False]
