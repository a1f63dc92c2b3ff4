"""The frame pump of a real session: the thread that reads a frame source into a bounded queue.

A file is paced to its rate by the source itself. A full queue means the consumer fell behind
a real-time source: the frame is counted as dropped (a camera would have dropped it too). A
source read without pacing waits for room instead, and is never dropped from.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

from piflog.errors import InputError, PiflogError
from piflog.vision.sources import Frame, FrameSource


class FramePump(threading.Thread):
    """Reads the source into a queue; drops (and counts) frames a real-time source delivers
    while the queue is full."""

    END = None

    def __init__(
        self, source: FrameSource, depth: int, on_first: Callable[[int], None] | None = None
    ) -> None:
        super().__init__(name="piflog-frames", daemon=True)
        self.source = source
        self.on_first = on_first  # called with the first frame's time, before it is queued
        self.queue: queue.Queue[Frame | None] = queue.Queue(maxsize=depth)
        self.read = 0
        self.dropped = 0
        self.dropped_indices: list[int] = []
        self.discarded = 0  # read, then thrown away when the session ended before them
        self.error: BaseException | None = None
        self._halt = threading.Event()
        self._finished = False

    def run(self) -> None:
        try:
            for frame in self.source.frames():
                if self._halt.is_set():
                    break
                self.read += 1
                if self.read == 1 and self.on_first is not None:
                    self.on_first(frame.time_ns)
                if self.source.realtime:
                    try:
                        self.queue.put_nowait(frame)
                    except queue.Full:
                        self.dropped += 1
                        self.dropped_indices.append(frame.index)
                    continue
                while True:
                    try:
                        self.queue.put(frame, timeout=0.2)
                        break
                    except queue.Full:
                        if self._halt.is_set():
                            self.discarded += 1
                            break
        except BaseException as exc:  # raised on the consumer's thread
            self.error = exc
        finally:
            while not self._halt.is_set():
                try:
                    self.queue.put(self.END, timeout=0.2)
                    break
                except queue.Full:
                    continue

    def _drain(self) -> None:
        while True:
            try:
                frame = self.queue.get_nowait()
            except queue.Empty:
                return
            if frame is not None:
                self.discarded += 1

    def finish(self) -> None:
        """Stop reading; frames still queued are counted as discarded; consumers get END."""
        if self._finished:
            return
        self._finished = True
        self._halt.set()
        self._drain()
        self.join(timeout=5)
        self._drain()
        self.queue.put(self.END)

    def get(self, timeout: float | None = None) -> Frame | None:
        frame = self.queue.get(timeout=timeout)
        if frame is None and self.error is not None:
            if isinstance(self.error, PiflogError):
                raise self.error
            raise InputError(f"source {self.source.name}: reading failed: {self.error}")
        return frame
