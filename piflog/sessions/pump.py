"""The frame pump of a real session: the thread that reads a frame source into a bounded queue.

A file is paced to its rate by the source itself. A full queue means the consumer fell behind
a real-time source: the frame is counted as dropped (a camera would have dropped it too). A
source read without pacing waits for room instead, and is never dropped from.

A pausable pump (a video or an image folder replayed at its own rate, while an operator is
prompted) paces the file itself on a clock that stops while paused: the file stands still
during a prompt, as a robot does between trials, and its frames keep their own times (the
file's clock, on which a CSV wrench stream beside it counts). A camera cannot pause.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

from piflog.errors import InputError, PiflogError
from piflog.vision.sources import Frame, FrameSource, ImageFolderSource, VideoSource


def can_pause(source: FrameSource) -> bool:
    """Whether ``source`` can stand still: a video or an image folder replayed at its own
    rate (a camera, or a file read as fast as possible, cannot or need not)."""
    return isinstance(source, VideoSource | ImageFolderSource) and source.realtime


class FramePump(threading.Thread):
    """Reads the source into a queue; drops (and counts) frames a real-time source delivers
    while the queue is full.

    ``paused``: a file source (:func:`can_pause`) that starts paused and plays only between
    :meth:`resume` and :meth:`pause`; :meth:`now_ns` is then the file's own clock."""

    END = None

    def __init__(
        self,
        source: FrameSource,
        depth: int,
        on_first: Callable[[int], None] | None = None,
        *,
        paused: bool = False,
    ) -> None:
        super().__init__(name="piflog-frames", daemon=True)
        self.source = source
        self.on_first = on_first  # called with the first frame's time, before it is queued
        self.queue: queue.Queue[Frame | None] = queue.Queue(maxsize=depth)
        self.read = 0
        self.queued = 0  # frames put on the queue (read, less dropped and discarded)
        self.dropped = 0
        self.dropped_indices: list[int] = []
        self.discarded = 0  # read, then thrown away when the session ended before them
        self.error: BaseException | None = None
        self._halt = threading.Event()
        self._finished = False
        self.realtime = source.realtime
        self.pausable = paused and can_pause(source)
        if self.pausable:
            # the source reads without sleeping; this thread paces its frames instead (each
            # stamped by the source at the file's own time: t0 + index / fps)
            source.realtime = False
        self._gate = threading.Condition()
        self._playing_since: int | None = None  # monotonic ns; None while paused
        self._played_ns = 0  # play time before the current run
        self._origin_ns: int | None = None  # the first frame's time: the file's t = 0
        self._held_due: int | None = None  # play time at which the frame in hand is due
        self._done = False  # no frame will be queued any more

    # ----------------------------------------------------------------- the file's clock

    def _elapsed(self) -> int:
        """Play time (ns) of a pausable file: monotonic time while playing (under _gate)."""
        running = 0 if self._playing_since is None else time.monotonic_ns() - self._playing_since
        return self._played_ns + running

    def now_ns(self) -> int:
        """The recording's clock now: for a pausable file its own clock (it stands still
        while paused), else the wall clock."""
        if not self.pausable:
            return time.time_ns()
        with self._gate:
            while self._origin_ns is None and not self._done:
                self._gate.wait(0.05)  # the first frame, read at once, sets the origin
            if self._origin_ns is None:
                return time.time_ns()
            return self._origin_ns + self._elapsed()

    def pause(self) -> None:
        """Stand the file still; returns once every frame due before this moment is queued.
        (Nothing for a source that cannot pause.)"""
        if not self.pausable:
            return
        with self._gate:
            if self._playing_since is not None:
                self._played_ns += time.monotonic_ns() - self._playing_since
                self._playing_since = None
            frozen = self._played_ns
            while not self._done and not (self._held_due is not None and self._held_due >= frozen):
                self._gate.wait(0.05)

    def resume(self) -> None:
        """Play the file on from where it stood."""
        if not self.pausable:
            return
        with self._gate:
            if self._playing_since is None:
                self._playing_since = time.monotonic_ns()
            self._gate.notify_all()

    def _deliver_paced(self, frame: Frame) -> bool:
        """Queue ``frame`` of a pausable file once its time has come in play time; False
        when halted first."""
        assert self._origin_ns is not None
        due = frame.time_ns - self._origin_ns
        with self._gate:
            self._held_due = due
            self._gate.notify_all()
            while not self._halt.is_set():
                playing = self._playing_since is not None
                left = due - self._elapsed()
                if left < 0 or (left == 0 and playing):  # due: at the pause itself, held
                    self._held_due = None
                    self._put_realtime(frame)
                    return True
                self._gate.wait(min(left / 1e9, 0.1) if playing and left > 0 else 0.1)
            self._held_due = None
            return False

    # ----------------------------------------------------------------- the thread

    def _put_realtime(self, frame: Frame) -> None:
        try:
            self.queue.put_nowait(frame)
            self.queued += 1
        except queue.Full:
            self.dropped += 1
            self.dropped_indices.append(frame.index)

    def run(self) -> None:
        try:
            for frame in self.source.frames():
                if self._halt.is_set():
                    break
                self.read += 1
                if self.read == 1:
                    with self._gate:
                        self._origin_ns = frame.time_ns
                        self._gate.notify_all()
                    if self.on_first is not None:
                        self.on_first(frame.time_ns)
                if self.pausable:
                    if not self._deliver_paced(frame):
                        self.discarded += 1
                        break
                    continue
                if self.realtime:
                    self._put_realtime(frame)
                    continue
                while True:
                    try:
                        self.queue.put(frame, timeout=0.2)
                        self.queued += 1
                        break
                    except queue.Full:
                        if self._halt.is_set():
                            self.discarded += 1
                            break
        except BaseException as exc:  # raised on the consumer's thread
            self.error = exc
        finally:
            with self._gate:
                self._done = True
                self._gate.notify_all()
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
        with self._gate:
            self._gate.notify_all()
        self._drain()
        self.join(timeout=5)
        self._drain()
        self.queue.put(self.END)
        if self.pausable:
            self.source.realtime = self.realtime  # as it was given

    def get(self, timeout: float | None = None) -> Frame | None:
        frame = self.queue.get(timeout=timeout)
        if frame is None and self.error is not None:
            if isinstance(self.error, PiflogError):
                raise self.error
            raise InputError(f"source {self.source.name}: reading failed: {self.error}")
        return frame
