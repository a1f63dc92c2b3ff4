"""Camera sources: video file, image folder, the simulator's camera (a source made here, for
the tests only); timestamps and pacing."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator

import cv2
import numpy as np
import pytest

from piflog.errors import InputError
from piflog.vision.sources import Frame, ImageFolderSource, VideoSource, open_source


class SimCameraSource:
    """The simulator's camera as a frame source (the interface any ``render()`` and ``clock()``
    fit): ``render()`` returns the current frame (BGR or gray), ``clock()`` the simulation
    time in ns. One frame per call of :meth:`frames`' iterator, never paced."""

    realtime: bool = False
    frame_count: int | None = None
    frame_size: tuple[int, int] | None = None

    def __init__(
        self,
        render: Callable[[], np.ndarray],
        clock: Callable[[], int],
        *,
        fps: float = 30.0,
        name: str = "sim camera",
    ) -> None:
        self._render = render
        self._clock = clock
        self.fps = fps
        self.name = name

    def frames(self) -> Iterator[Frame]:
        index = 0
        while True:
            yield Frame(index, int(self._clock()), self._render())
            index += 1

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("src") / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25, (64, 48))
    for i in range(20):
        writer.write(np.full((48, 64, 3), 10 * i, np.uint8))
    writer.release()
    return path


def test_video_fast_uses_a_virtual_clock(video):
    src = VideoSource(video, realtime=False)
    assert src.fps == 25 and src.frame_count == 20
    frames = list(src.frames())
    assert [f.index for f in frames] == list(range(20))
    assert np.diff([f.time_ns for f in frames]).tolist() == [40_000_000] * 19
    assert all(f.jpeg is not None and f.jpeg[:2] == b"\xff\xd8" for f in frames)
    assert abs(int(frames[7].image.mean()) - 70) <= 2


def test_video_realtime_is_paced(video):
    t0 = time.monotonic()
    frames = list(itertools.islice(VideoSource(video, realtime=True).frames(), 10))
    assert time.monotonic() - t0 >= 9 / 25 - 0.01
    gaps = np.diff([f.time_ns for f in frames]) / 1e6
    assert np.median(gaps) == pytest.approx(40, abs=5)


def test_image_folder_sorted_by_name(tmp_path):
    for name, value in (("b.png", 20), ("a.jpg", 10), ("c.png", 30)):
        cv2.imwrite(str(tmp_path / name), np.full((8, 8, 3), value, np.uint8))
    (tmp_path / "notes.txt").write_text("not an image")
    src = ImageFolderSource(tmp_path, fps=10, realtime=False)
    frames = list(src.frames())
    assert [int(f.image.mean()) for f in frames] == [10, 20, 30]
    assert frames[0].jpeg == (tmp_path / "a.jpg").read_bytes() and frames[1].jpeg is None
    assert isinstance(open_source(str(tmp_path)), ImageFolderSource)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no images"):
        open_source(str(empty))
    with pytest.raises(InputError, match=r"absent\.avi: no such file or folder"):
        open_source(str(tmp_path / "absent.avi"))
    with pytest.raises(InputError, match="camera index"):  # neither a number nor a path
        open_source("webcam")


def test_sim_camera_source():
    from piflog.sim.world import Scene

    clock = itertools.count(0, 33_333_333)
    with Scene() as scene:
        src = SimCameraSource(lambda: scene.render()[0], lambda: next(clock), fps=30)
        frames = list(itertools.islice(src.frames(), 3))
    assert [f.time_ns for f in frames] == [0, 33_333_333, 66_666_666]
    assert frames[0].image.shape == (480, 640, 3)
