"""Camera sources behind one interface: a camera device index, a video file, a folder of
images (sorted by name). Each yields :class:`Frame` objects with a timestamp; a frame keeps its
original JPEG bytes when it came as JPEG, so it is never re-encoded.

``realtime`` sources deliver frames at the source rate (a camera always does; a video or folder
is paced to its own rate when asked); the others as fast as they are read, stamped with a
virtual clock ``t0 + index / fps`` so trials cut from them never overlap in time.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from piflog.errors import InputError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


@dataclass(frozen=True)
class Frame:
    index: int  # 0-based position in the source
    time_ns: int
    image: np.ndarray  # BGR or gray
    jpeg: bytes | None = None  # the frame's own JPEG bytes, when it came as JPEG


class FrameSource(Protocol):
    name: str
    fps: float
    realtime: bool
    frame_count: int | None  # known for files and folders
    frame_size: tuple[int, int] | None  # (width, height) when known before the first frame

    def frames(self) -> Iterator[Frame]: ...

    def close(self) -> None: ...


def _is_full_jpeg(data: bytes) -> bool:
    """A JPEG that any decoder reads: SOI first, and its own Huffman tables (AVI MJPEG frames
    may leave out the DHT segment, which only some decoders tolerate)."""
    return data[:2] == b"\xff\xd8" and b"\xff\xc4" in data[: min(len(data), 4096)]


class _Pacer:
    """Sleeps until frame i is due at t0 + i / fps (real-time replay of a file). A frame is
    stamped with its due time, the file's own clock from its first frame, whether or not it
    is paced: what a CSV wrench stream beside the file counts its t_s on (a late wake-up would
    otherwise shift a frame against the samples that belong to it)."""

    def __init__(self, fps: float, realtime: bool) -> None:
        self.period_ns = round(1e9 / fps)
        self.realtime = realtime
        self.t0 = time.time_ns()
        self._mono0 = time.monotonic_ns()

    def stamp(self, index: int) -> int:
        due = index * self.period_ns
        if self.realtime:
            wait = (self._mono0 + due - time.monotonic_ns()) / 1e9
            if wait > 0:
                time.sleep(wait)
        return self.t0 + due


def _capture_size(cap: cv2.VideoCapture) -> tuple[int, int] | None:
    width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
    height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
    return (width, height) if width > 0 and height > 0 else None


class CameraSource:
    """A camera device (``cv2.VideoCapture(index)``); frames are stamped when read."""

    realtime: bool = True
    frame_count: int | None = None

    def __init__(self, index: int, *, width: int | None = None, height: int | None = None) -> None:
        self.name = f"camera {index}"
        # a missing device makes OpenCV log two WARN lines of its own; the InputError says it
        logging = getattr(cv2, "utils", None) and getattr(cv2.utils, "logging", None)
        previous = logging.getLogLevel() if logging else None
        if logging:
            logging.setLogLevel(logging.LOG_LEVEL_ERROR)
        try:
            self._cap = cv2.VideoCapture(index)
        finally:
            if logging:
                logging.setLogLevel(previous)
        if not self._cap.isOpened():
            raise InputError(f"source {index}: no camera with that index can be opened")
        if width:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 30.0)
        self.frame_size = _capture_size(self._cap)

    def frames(self) -> Iterator[Frame]:
        index = 0
        while True:
            ok, image = self._cap.read()
            if not ok:
                return
            yield Frame(index, time.time_ns(), image)
            index += 1

    def close(self) -> None:
        self._cap.release()


class VideoSource:
    """A video file. MJPEG frames are taken as the file's own JPEG bytes (decoded once for
    detection, never re-encoded)."""

    def __init__(self, path: str | os.PathLike[str], *, realtime: bool = True) -> None:
        self.path = Path(path)
        self.name = str(self.path)
        self.realtime = realtime
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise InputError(f"source {self.path}: not a video file OpenCV can read")
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0) or 30.0
        count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self.frame_count: int | None = count if count > 0 else None
        self.frame_size = _capture_size(self._cap)
        fourcc = int(self._cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little")
        self._raw = fourcc.upper() == b"MJPG" and bool(self._cap.set(cv2.CAP_PROP_FORMAT, -1))

    def frames(self) -> Iterator[Frame]:
        pacer = _Pacer(self.fps, self.realtime)
        index = 0
        while True:
            ok, data = self._cap.read()
            if not ok or data is None or data.size == 0:
                return
            jpeg = None
            if self._raw:
                jpeg = data.tobytes()
                image = cv2.imdecode(data, cv2.IMREAD_COLOR)
                if image is None:
                    raise InputError(f"source {self.path}: frame {index} is not a readable JPEG")
                if not _is_full_jpeg(jpeg):
                    jpeg = None
            else:
                image = data
            yield Frame(index, pacer.stamp(index), image, jpeg)
            index += 1

    def close(self) -> None:
        self._cap.release()


class ImageFolderSource:
    """The images of a folder, sorted by name, at ``fps`` (default 30)."""

    def __init__(
        self, path: str | os.PathLike[str], *, fps: float = 30.0, realtime: bool = True
    ) -> None:
        self.path = Path(path)
        self.name = str(self.path)
        self.fps = float(fps)
        self.realtime = realtime
        self.files = sorted(
            p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
        )
        if not self.files:
            raise InputError(
                f"source {self.path}: folder holds no images ({', '.join(IMAGE_SUFFIXES)})"
            )
        self.frame_count: int | None = len(self.files)
        first = cv2.imread(str(self.files[0]), cv2.IMREAD_UNCHANGED)
        self.frame_size = None if first is None else (first.shape[1], first.shape[0])

    def frames(self) -> Iterator[Frame]:
        pacer = _Pacer(self.fps, self.realtime)
        for index, file in enumerate(self.files):
            data = file.read_bytes()
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise InputError(f"source {file}: not a readable image")
            jpeg = (
                data if file.suffix.lower() in (".jpg", ".jpeg") and _is_full_jpeg(data) else None
            )
            yield Frame(index, pacer.stamp(index), image, jpeg)

    def close(self) -> None:
        pass


def open_source(
    spec: str, *, realtime: bool = True, fps: float | None = None
) -> CameraSource | VideoSource | ImageFolderSource:
    """``SRC`` of ``piflog record real``: an integer is a camera index, a folder an image
    folder, a file a video."""
    text = spec.strip()
    if text.isdigit():
        return CameraSource(int(text))
    path = Path(text)
    if path.is_dir():
        return ImageFolderSource(path, fps=fps or 30.0, realtime=realtime)
    if path.is_file():
        return VideoSource(path, realtime=realtime)
    if path.suffix or len(path.parts) > 1:  # meant as a file or folder
        raise InputError(f"source {spec}: no such file or folder (expected a video or images)")
    raise InputError(
        f"source {spec!r}: expected a camera index (0, 1, ...), an image folder or a video file"
    )
